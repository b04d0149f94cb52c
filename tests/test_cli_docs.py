"""docs/cli.md is generated from rtbench's parser (benchmarks/gen_cli_docs.py): it fails while stale."""

from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_cli_reference_is_the_parsers():
    spec = importlib.util.spec_from_file_location("gen_cli_docs", ROOT / "benchmarks" / "gen_cli_docs.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    text = (ROOT / "docs" / "cli.md").read_text(encoding="utf-8")
    assert text == mod.generate(), "docs/cli.md is stale: run python benchmarks/gen_cli_docs.py"
    for command in ("run", "render", "compare", "fetch-models", "compare-runs", "view"):
        assert f"## rtbench {command}\n" in text
