"""The big-scenes kind (rtbench.kinds.big_scenes): builders, memory checks before allocating,
tables, figures and the report section."""

from __future__ import annotations

import io

import pandas as pd
import pytest

from rtbench import experiments as exps
from rtbench import kinds, outputs, runner
from rtbench.kinds import big_scenes as bs

TINY = """
title = "tiny big scenes"
kind = "big-scenes"
scenes = ["soup:300", "grid:sphere:2x1"]
resolutions = ["64x48"]
warmup = 0
repeats = 2
"""


def run_tiny(tmp_path, backends="numba,embree"):
    p = tmp_path / "bigtiny.toml"
    p.write_text(TINY)
    out = tmp_path / "run"
    s = runner.run([str(p)], out, backends=backends, stream=io.StringIO())
    tables, figures = outputs.make(out)
    return out, s, tables, figures


def test_shipped_experiment_is_in_all_and_validates():
    spec = exps.load("big-scenes")
    assert spec["kind"] == "big-scenes" and "grid:stanford-bunny:32x32" in spec["scenes"]
    assert "big-scenes" in [s["name"] for s in exps.expand(["all"])]
    assert kinds.get("big-scenes").builds_bvh


def test_tiny_run_rows_tables_figures_section(tmp_path):
    out, s, tables, figures = run_tiny(tmp_path)
    assert not s["failures"]
    df = pd.read_csv(out / "big_scenes.csv")
    assert set(df.backend) == {"numba", "embree"} and (df.status == "ok").all()
    nb = df[df.backend == "numba"]
    assert set(nb.builder) == {"binned"} and (nb.sah_cost > 0).all() and (nb.bvh_bytes > 0).all()
    assert set(df[df.backend == "embree"].builder) == {"own"}
    assert (df.fps > 0).all() and (df.build_mtris_per_s > 0).all()
    for name in ("big_scenes_fps", "big_scenes_build", "big_scenes_limits"):
        assert (out / f"{name}.csv").is_file(), name
    for f in ("fig_big_fps", "fig_big_build", "fig_big_sah"):
        assert (out / "figures" / f"{f}.png").is_file(), f
    secs = kinds.get("big-scenes").sections(None, {**tables, "big_scenes": df}, figures)
    assert secs and secs[0].anchor == "big-scenes"


def test_an_experiment_names_its_builders(tmp_path):
    """builders = [...] measures those alone; a backend with none of them is not planned."""
    p = tmp_path / "own.toml"
    p.write_text(TINY + 'builders = ["own"]\n')
    out = tmp_path / "run"
    s = runner.run([str(p)], out, backends="numba,embree", stream=io.StringIO())
    outputs.make(out)
    df = pd.read_csv(out / "big_scenes.csv")
    assert not s["failures"] and s["cells"] == 2
    assert set(df.backend) == {"embree"} and set(df.builder) == {"own"}
    p.write_text(TINY + 'builders = ["lbvh"]\n')
    from rtbench.core.errors import RtbenchError

    with pytest.raises(RtbenchError, match="nothing to measure: .*none of numba, embree has a builder of lbvh"):
        runner.run([str(p)], tmp_path / "run2", backends="numba,embree", stream=io.StringIO())

    class B:
        own_bvh = False
        device_builders = ("lbvh", "lbvh-treelet")

    assert bs.builders_of(B, ["lbvh-treelet", "own"]) == ["lbvh-treelet"]
    assert bs.builders_of(B) == ["binned", "lbvh", "lbvh-treelet"]


@pytest.mark.parametrize("extra, message", [
    ('builders = ["lbvh", "fast"]', r"'builders': unknown 'fast'; valid: binned, lbvh, lbvh-treelet, own"),
    ('builders = []', r"'builders' must be a non-empty list of strings"),
])
def test_builders_are_checked_when_the_file_loads(tmp_path, extra, message):
    from rtbench.core.errors import RtbenchError

    p = tmp_path / "bad.toml"
    p.write_text(TINY + extra + "\n")
    with pytest.raises(RtbenchError, match=message):
        exps.load(str(p))


def test_builders_belong_to_the_big_scenes_kind(tmp_path):
    from rtbench.core.errors import RtbenchError

    assert set(exps.KIND_OPTIONS) == {o for k in kinds.every() for o in k.options}

    p = tmp_path / "fps.toml"
    p.write_text(TINY.replace('kind = "big-scenes"', 'kind = "fps"') + 'builders = ["own"]\n')
    with pytest.raises(RtbenchError, match="'builders' is read by the big-scenes kind only, not by 'fps'"):
        exps.load(str(p))


def test_derived_tables(tmp_path):
    out, _, tables, _ = run_tiny(tmp_path)
    df = pd.read_csv(out / "big_scenes.csv")
    got = kinds.get("big-scenes").tables(type("R", (), {"tables": {"big_scenes": df}})())
    assert set(got) == {"big_scenes_fps", "big_scenes_ttff", "big_scenes_build", "big_scenes_limits"}
    assert got["big_scenes_build"].sah_vs_binned.dropna().eq(1.0).all()
    # time to first frame: every measured row, the binned build's wall time in it, every line a column
    ok = df[df.status == "ok"]
    assert (ok.ttff_ms > 0).all() and (ok.ttff_ms >= ok.prepare_wall_ms + ok.first_frame_wall_ms - 0.01).all()
    binned = ok[ok.builder == "binned"]
    assert (binned.ttff_ms >= binned.build_wall_ms - 0.01).all()
    assert set(got["big_scenes_ttff"].columns) >= set(ok.backend + " (" + ok.builder + ")")


def test_a_scene_that_does_not_fit_is_a_row_and_nothing_is_allocated(tmp_path, monkeypatch):
    from rtbench.tracers.numba_cpu import NumbaBackend

    monkeypatch.setattr(bs, "host_available", lambda: 1000)  # 1000 bytes free
    called = []
    monkeypatch.setattr(NumbaBackend, "prepare", lambda self, *a, **k: called.append(1))
    monkeypatch.setattr(bs.BigScenes, "_build_binned", staticmethod(lambda *a: called.append(2)))
    out, s, _, _ = run_tiny(tmp_path, backends="numba")
    df = pd.read_csv(out / "big_scenes.csv")
    assert not called and not s["failures"]
    assert (df.status == "does not fit").all() and (df.fit_where == "host").all()
    assert (df.need_bytes > df.have_bytes).all()
    assert df.error.str.contains("does not fit the host memory").all() and not df.error.str.contains("\n").any()


def test_estimates_grow_with_triangles_and_pixels():
    class B:
        kind, own_bvh = "gpu", False
        device_builders = ("lbvh",)

    small = bs.estimate(B(), "lbvh", 1000, 100, False)
    big = bs.estimate(B(), "lbvh", 10**8, 100, False)
    assert big["gpu"] > 100 * small["gpu"] and big["gpu"] >= 10**8 * bs.EST["lbvh_gpu"]
    assert bs.builders_of(B()) == ["binned", "lbvh"]
    B.own_bvh = True
    assert bs.builders_of(B()) == ["own"]


def test_binned_build_shared_by_a_scenes_backends_and_skipped_past_the_budget(tmp_path, monkeypatch):
    builds = []
    real = bs.BigScenes._build_binned
    monkeypatch.setattr(bs.BigScenes, "_build_binned", staticmethod(lambda s, row: builds.append(s.name) or real(s, row)))
    p = tmp_path / "two.toml"
    p.write_text(TINY.replace('"soup:300", "grid:sphere:2x1"', '"soup:300"'))
    runner.run([str(p)], tmp_path / "r1", backends="numba,cuda-thesis,cuda", stream=io.StringIO())
    assert builds == ["soup:300"]  # numba here; the GPU backends skip without a GPU
    monkeypatch.setattr(bs, "BINNED_S_PER_TRI", 10.0)
    runner.run([str(p)], tmp_path / "r2", backends="numba", stream=io.StringIO())
    outputs.make(tmp_path / "r2")
    df = pd.read_csv(tmp_path / "r2" / "big_scenes.csv")
    assert (df.status == "skipped").all() and df.error.str.contains("predicted").all()


def test_a_builder_that_fails_is_its_row(tmp_path, monkeypatch):
    from rtbench.core.errors import RtbenchError
    from rtbench.tracers.numba_cpu import NumbaBackend

    def boom(self, *a, **k):
        raise RtbenchError("out of something")

    monkeypatch.setattr(NumbaBackend, "prepare", boom)
    out, s, _, _ = run_tiny(tmp_path, backends="numba")
    df = pd.read_csv(out / "big_scenes.csv")
    assert (df.status == "failed").all() and df.error.eq("out of something").all()


class _ToyGPU:
    """A GPU backend as the kind sees one: a device builder, prepare() recording what it got."""

    name, kind, own_bvh = "toy-gpu", "gpu", False
    device_builders = ("lbvh",)

    def __init__(self):
        self.prepared = []

    def prepare(self, scene, bvh=None, builder="binned"):
        from rtbench.tracers.base import Prepared

        self.prepared.append((builder, bvh is not None))
        stats = {"bytes": 64 * scene.n_triangles, "sah_cost": 2.0 if builder == "lbvh" else 1.6, "nodes": 3}
        return Prepared(scene, None, {"build_ms": 1.5, "upload_ms": 0.1}, stats)

    def render(self, prep, cam, w, h):
        import numpy as np

        from rtbench.tracers.base import Frame

        return Frame(np.zeros((h, w, 3), np.uint8), w * h, {"frame_ms": 0.5}, {})


def _ctx(backend, spec="soup:200"):
    from rtbench.cells import Cell, Context
    from rtbench.core.scenes import load_scene

    cell = Cell("big-scenes", "big-scenes", backend.name, spec, 32, 24, repeats=3, warmup=1)
    return Context(cell, load_scene(spec), None, backend, None)


def test_device_builder_rows_and_gpu_fit(monkeypatch):
    monkeypatch.setattr(bs, "gpu_free", lambda: (80 << 30, 80 << 30))
    monkeypatch.setattr(bs, "l2_bytes", lambda: 50 << 20)
    b = _ToyGPU()
    rows = kinds.get("big-scenes").measure(_ctx(b))[bs.TABLE]
    assert [r["builder"] for r in rows] == ["binned", "lbvh"] and all(r["status"] == "ok" for r in rows)
    assert b.prepared == [("binned", True), ("lbvh", False)]  # binned: rtbench's BVH handed over; lbvh: built there
    assert rows[1]["build_where"] == "gpu" and rows[0]["build_where"] == "cpu"
    assert rows[1]["fps"] == 2000 and rows[1]["l2_bytes"] == 50 << 20 and rows[1]["sah_cost"] == 2.0
    monkeypatch.setattr(bs, "gpu_free", lambda: (1000, 80 << 30))  # 1000 bytes free on the device
    b = _ToyGPU()
    rows = kinds.get("big-scenes").measure(_ctx(b))[bs.TABLE]
    assert all(r["status"] == "does not fit" and r["fit_where"] == "gpu" for r in rows) and not b.prepared
    assert "80.00 GiB" in rows[0]["error"]


def test_binned_rate_comes_from_the_run_folders_cells(tmp_path):
    import json
    import math

    from rtbench.cells import Context

    (tmp_path / "cells").mkdir()
    rows = [{"builder": "binned", "build_ms": 2000.0, "triangles": 10**6}, {"builder": "own", "build_ms": 9e9, "triangles": 10**6}]
    cell = {"experiment": "e", "kind": "big-scenes", "backend": "numba", "scene": "soup:1000", "width": 8, "height": 8}
    (tmp_path / "cells" / "a.json").write_text(json.dumps({"cell": cell, "tables": {bs.TABLE: rows}}), encoding="utf-8")
    (tmp_path / "cells" / "torn.json").write_text("{", encoding="utf-8")
    ctx = Context(None, None, None, None, tmp_path)
    assert bs.binned_rate(ctx) == pytest.approx(2.0 / (1e6 * math.log2(1e6)))
    fresh = Context(None, None, None, None, None)
    assert bs.binned_rate(fresh) == pytest.approx(bs.BINNED_S_PER_TRI / math.log2(1e6))


def test_cli_builder_on_the_device_or_one_line(capsys):
    from rtbench import cli

    rc = cli.main(["render", "--scene", "grid:cow:1x1", "--backend", "numba", "--builder", "lbvh",
                   "--width", "32", "--height", "24", "--out", "/dev/null"])
    err = capsys.readouterr().err
    assert rc not in (0, None) and "unknown BVH builder 'lbvh'" in err and "Traceback" not in err


@pytest.mark.gpu
@pytest.mark.parametrize("builder", ["lbvh", "lbvh-treelet"])
def test_compare_cuda_with_its_gpu_built_bvh_on_a_grid(capsys, builder):
    from rtbench import cli, tracers

    why = tracers.availability("cuda")
    if why:
        pytest.skip(f"cuda: {why}")
    rc = cli.main(["compare", "--backend", "cuda", "--reference", "embree", "--builder", builder,
                   "--scene", "grid:stanford-bunny:2x2", "--width", "320", "--height", "240"])
    assert rc in (0, None), capsys.readouterr()
