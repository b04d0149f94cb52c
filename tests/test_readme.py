"""README's "What rtbench guarantees": every test a promise names exists (a renamed or removed
test would leave a promise kept by nothing), and the section names at least one test per promise."""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _section() -> str:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    part = text.split("## What rtbench guarantees", 1)[1]
    return part.split("\n## ", 1)[0]


def _tests(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    return {n.name for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))}


def test_every_named_test_exists():
    sec = _section()
    current = None
    missing = []
    for m in re.finditer(r"`((?:tests/[\w/]+\.py|\.ci/run)?)(?:::(\w+))?`", sec):
        path, name = m.group(1), m.group(2)
        if path:
            current = ROOT / path
            assert current.is_file(), f"README names {path}, which does not exist"
        if name:
            assert current is not None, f"::{name} follows no test file"
            if name not in _tests(current):
                missing.append(f"{current.relative_to(ROOT)}::{name}")
    assert not missing, f"README names tests that do not exist: {missing}"


def test_every_promise_names_a_test():
    promises = re.split(r"\n- ", "\n" + _section().split("\n- ", 1)[1])
    for p in promises:
        if p.strip():
            assert re.search(r"`(tests/\w+\.py|\.ci/run|::\w+)", p), f"a promise names no test: {p[:80]!r}"
