"""benchmarks/bench_fast.py without a GPU: it says why in its JSON and exits 1; a bad section is refused."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

from rtbench import tracers
SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_fast.py"


def _bench():
    spec = importlib.util.spec_from_file_location("bench_fast", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_unknown_section_is_refused(capsys):
    assert _bench().main(["--sections", "meta,nope"]) == 2
    assert "nope" in capsys.readouterr().err


@pytest.mark.skipif(tracers.availability("cuda") is None, reason="cuda is available here: the bench would run")
def test_without_cuda_the_report_says_why(tmp_path):
    out = tmp_path / "bench.json"
    assert _bench().main(["--out", str(out)]) == 1
    rep = json.loads(out.read_text(encoding="utf-8"))
    assert rep["unavailable"] and rep["default_variant"]
