"""Third-party backends through the entry-point group ``rtbench.backends`` (rtbench.tracers): a
toy package installed beside rtbench (its module plus a *.dist-info with entry_points.txt on
PYTHONPATH, as pip would leave it) is found, checked by `rtbench compare` against Embree, and a
broken plug-in is 'unavailable: why', not a crash."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from rtbench import tracers

TOY = Path(__file__).parent / "data" / "plugin" / "toy_rtbench.py"


def install_toy(site: Path, extra: str = "") -> Path:
    """The toy as an installed distribution: module + dist-info (METADATA, entry_points.txt)."""
    site.mkdir(parents=True, exist_ok=True)
    shutil.copy(TOY, site / TOY.name)
    info = site / "toy_rtbench-0.1.dist-info"
    info.mkdir(exist_ok=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: toy-rtbench\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[rtbench.backends]\ntoy = toy_rtbench:ToyBackend\n" + extra)
    return site


def _cli(site: Path, *args, cwd: Path):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(site)] + [p for p in [os.environ.get("PYTHONPATH")] if p]))
    return subprocess.run([sys.executable, "-m", "rtbench.cli", *args], env=env, cwd=cwd, capture_output=True,
                          text=True, timeout=600)


def test_toy_backend_through_an_entry_point_passes_compare(tmp_path):
    if tracers.availability(tracers.REFERENCE):
        pytest.skip(f"{tracers.REFERENCE}: {tracers.availability(tracers.REFERENCE)}")
    site = install_toy(tmp_path / "site", "broken = toy_rtbench_missing:Nothing\nnotabackend = json:dumps\n")
    r = _cli(site, "compare", "--backend", "toy", "--reference", "embree", "--scene", "sphere", "--width", "32",
             "--height", "24", "--json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert res["backend"] == "toy" and res["reference"] == "embree" and res["passed"], res["failures"]
    assert res["hit_agreement"] == 1.0

    r = _cli(site, "backends", "--json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    by = {row["backend"]: row for row in json.loads(r.stdout)}
    assert by["toy"]["available"] and by["toy"]["declares"]["own_bvh"] is True
    assert by["toy"]["declares"]["kind"] == "cpu" and by["toy"]["declares"]["requires"] == ["numpy"]
    assert not by["broken"]["available"] and "toy_rtbench_missing" in by["broken"]["why"]
    assert not by["notabackend"]["available"] and "not a rtbench" in by["notabackend"]["why"]
    assert by["embree"]["available"]  # the built-ins are all still there
    assert list(by)[:len(tracers.REGISTRY)] == list(tracers.REGISTRY)


def test_an_entry_point_cannot_replace_a_built_in(tmp_path, monkeypatch):
    site = install_toy(tmp_path / "site", "numba = toy_rtbench:ToyBackend\n")
    monkeypatch.syspath_prepend(str(site))
    monkeypatch.setattr(tracers, "_plugins", None)
    monkeypatch.setattr(tracers, "_cache", {})
    assert "toy" in tracers.names() and tracers.names().count("numba") == 1
    assert tracers.backend_class("numba").__name__ == "NumbaBackend"
    assert tracers.backend_class("toy").__name__ == "ToyBackend"
    monkeypatch.setattr(tracers, "_plugins", None)  # the next test sees the installed set again


def test_unknown_backend_names_the_plugins_too(monkeypatch):
    from rtbench.core.errors import RtbenchError

    monkeypatch.setattr(tracers, "_plugins", {"toy": None})
    with pytest.raises(RtbenchError, match="valid: embree.*toy"):
        tracers.availability("no-such-backend")


def test_declared_defaults_are_the_base_contract():
    from rtbench.tracers.base import Backend

    for name in tracers.REGISTRY:
        c = tracers.contract(name)
        if not c:  # cannot even import here
            continue
        assert set(c) == set(Backend.CONTRACT) and c["kind"] in ("cpu", "gpu")
        cls = tracers.backend_class(name)
        if cls.counts_switch and tracers.availability(name) is None:  # a switch declared is a switch there
            b = cls()
            assert b.set_options(count=False) == {"count": True} and b.count is False
            b.close()
    assert tracers.declared("embree", "own_bvh") is True and tracers.declared("numba", "own_bvh") is False


def test_a_backend_that_cannot_render_rows_is_not_split(monkeypatch):
    """An ability off by default (split_rows) is refused where it is needed, by what is declared."""
    from rtbench import multigpu
    from rtbench.core.errors import RtbenchError
    from rtbench.core.scenes import sphere
    from rtbench.tracers.numba_cpu import NumbaBackend

    class NoRows(NumbaBackend):
        name = "norows"
        split_rows = False

    monkeypatch.setitem(tracers.REGISTRY, "norows", ("rtbench.tracers.numba_cpu", "NumbaBackend"))
    monkeypatch.setitem(tracers._cache, "norows", (NoRows, None))
    with pytest.raises(RtbenchError, match="split_rows"):
        multigpu.SplitRenderer("norows", sphere(), 2, fake=True)


def test_no_backend_name_is_tested_outside_its_module():
    """What a backend is comes from its declared attributes: no module of the application or core
    compares a backend's name with a built-in's (``b.name == "embree"``, ``backend in ("cuda", ...)``,
    ``name.startswith("cuda")``). The reference is a setting (tracers.REFERENCE), not a test."""
    import ast

    root = Path(__file__).resolve().parents[1] / "src" / "rtbench"
    names = set(tracers.REGISTRY)
    subjects = {"name", "backend", "backend_name", "b", "be"}

    def subject(n):
        return (isinstance(n, ast.Attribute) and n.attr in {"name", "backend"}) or (
            isinstance(n, ast.Name) and n.id in subjects)

    def literal(n):
        if isinstance(n, ast.Constant):
            return n.value in names
        return isinstance(n, (ast.Tuple, ast.List, ast.Set)) and any(
            isinstance(e, ast.Constant) and e.value in names for e in n.elts)

    bad = []
    for f in sorted(root.rglob("*.py")):
        for node in ast.walk(ast.parse(f.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Compare):
                sides = [node.left, *node.comparators]
                if any(subject(s) for s in sides) and any(literal(s) for s in sides):
                    bad.append(f"{f.relative_to(root.parent)}:{node.lineno}: {ast.unparse(node)}")
            elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                  and node.func.attr in ("startswith", "endswith") and subject(node.func.value)
                  and any(literal(a) for a in node.args)):
                bad.append(f"{f.relative_to(root.parent)}:{node.lineno}: {ast.unparse(node)}")
    assert not bad, "\n".join(bad)
