"""Every platform that can: rtbench installs and runs without embreex (no wheel for Linux
aarch64), no POSIX-only module at the top of any module, a clean sdist (the tests with what they
read; the commit it was made from, carried to the wheel built from it)."""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
import tarfile
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"

NO_EMBREEX = """
import sys
from importlib.machinery import PathFinder

class Hide(PathFinder):  # the path finder, blind to embreex: as if it had no wheel here
    @classmethod
    def find_spec(cls, name, path=None, target=None):
        if name == "embreex" or name.startswith("embreex."):
            return None
        return PathFinder.find_spec(name, path, target)

sys.meta_path[:] = [Hide if f is PathFinder else f for f in sys.meta_path]
import importlib.util
assert importlib.util.find_spec("embreex") is None
from rtbench.cli import main
sys.exit(main(sys.argv[1:]))
"""


def _without_embreex(*args, tmp_path):
    env = dict(os.environ, PYTHONPATH=str(SRC))
    return subprocess.run([sys.executable, "-c", NO_EMBREEX, *args], cwd=tmp_path, env=env, capture_output=True,
                          text=True, timeout=600)


def _requirement(name: str):
    from packaging.requirements import Requirement

    deps = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]["dependencies"]
    (req,) = [Requirement(d) for d in deps if Requirement(d).name == name]
    return req


@pytest.mark.parametrize("system,machine,wanted", [
    ("Linux", "x86_64", True), ("Darwin", "arm64", True), ("Darwin", "x86_64", True), ("Windows", "AMD64", True),
    ("Linux", "aarch64", False), ("Windows", "ARM64", False), ("Linux", "ppc64le", False),
])
def test_embreex_is_asked_for_where_it_has_wheels(system, machine, wanted):
    req = _requirement("embreex")
    assert req.marker.evaluate({"platform_system": system, "platform_machine": machine}) is wanted


def test_the_cli_works_without_embreex(tmp_path):
    r = _without_embreex("backends", "--json", tmp_path=tmp_path)
    assert r.returncode == 0, r.stderr
    rows = {b["backend"]: b for b in json.loads(r.stdout)}
    assert not rows["embree"]["available"] and "embreex" in rows["embree"]["why"] and "numba" in rows["embree"]["why"]
    assert rows["numba"]["available"]
    out = tmp_path / "f.png"
    r = _without_embreex("render", "--scene", "plane:8", "--width", "16", "--height", "16", "--frames", "1",
                         "--out", str(out), tmp_path=tmp_path)
    assert r.returncode == 0 and out.is_file(), r.stderr
    r = _without_embreex("compare", "--scene", "plane:8", "--width", "16", "--height", "16", tmp_path=tmp_path)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "reference backend 'embree' is unavailable here" in r.stderr and "--reference" in r.stderr


def test_compare_falls_back_to_numba_with_a_note(monkeypatch, capsys):
    from types import SimpleNamespace

    from rtbench import tracers
    from rtbench.commands import core

    monkeypatch.setattr(tracers, "availability", lambda n: "needs the Python package 'embreex'" if n == "embree" else None)
    assert core._reference(SimpleNamespace(reference=None, backend="warp")) == "numba"
    assert "checking against numba instead" in capsys.readouterr().err
    assert core._reference(SimpleNamespace(reference="cuda", backend="warp")) == "cuda"


POSIX_ONLY = {"fcntl", "termios", "pwd", "grp", "resource", "posix", "tty", "pty"}


def test_no_posix_only_module_at_the_top_of_any_module():
    for f in (SRC / "rtbench").rglob("*.py"):
        tree = ast.parse(f.read_text(encoding="utf-8"))
        for node in tree.body:
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module] if isinstance(node, ast.ImportFrom) and node.module else [])
            bad = {n.split(".")[0] for n in names} & POSIX_ONLY
            assert not bad, f"{f.relative_to(SRC)}:{node.lineno} imports {bad} at the top (not on Windows)"


def test_pyproject_says_what_runs_where():
    proj = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    cls = proj["classifiers"]
    assert any(c.startswith("Operating System :: ") for c in cls) and any("CUDA" in c for c in cls)
    assert proj["dynamic"] == ["version"] and "version" not in proj
    assert "embree" in proj["optional-dependencies"]


@pytest.mark.slow
def test_the_sdist_is_clean_and_carries_its_commit(tmp_path):
    pytest.importorskip("build")
    r = subprocess.run([sys.executable, "-m", "build", "--sdist", "-o", str(tmp_path), str(ROOT)],
                       capture_output=True, text=True, timeout=600, cwd=tmp_path)
    if r.returncode != 0:
        pytest.skip(f"cannot build the sdist here: {(r.stderr or r.stdout).strip().splitlines()[-1:]}")
    (sdist,) = tmp_path.glob("rtbench-*.tar.gz")
    with tarfile.open(sdist) as t:
        names = {n.split("/", 1)[1] for n in t.getnames() if "/" in n}
        top = next(iter(t.getnames())).split("/")[0]
        info = json.loads(t.extractfile(f"{top}/src/rtbench/_build_info.json").read())
    tracked = subprocess.run(["git", "-C", str(ROOT), "ls-files", "tests", "results", "benchmarks", "docs"],
                             capture_output=True, text=True)
    want = set(tracked.stdout.split()) if tracked.returncode == 0 else {"tests/conftest.py"}
    assert "tests/conftest.py" in want and want <= names, sorted(want - names)[:5]  # what the tests read
    assert not any(n.startswith(("runs/", "reports/", ".ci/")) or "__pycache__" in n for n in names)
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    assert info["commit"] == head
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", str(sdist), "-w", str(tmp_path)],
                       capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    (whl,) = tmp_path.glob("rtbench-*.whl")
    assert json.loads(zipfile.ZipFile(whl).read("rtbench/_build_info.json"))["commit"] == head
