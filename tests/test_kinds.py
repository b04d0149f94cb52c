"""rtbench.kinds: the registry, the protocol's defaults, and each kind's tables and figures
(the thesis's Appendix A tables and Figures 5.1-5.4, the peers' and refine's charts)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from PIL import Image

from rtbench import kinds, results
from rtbench.core.errors import RtbenchError
from rtbench.kinds import base, peers, refine, thesis
from test_outputs import run  # noqa: F401  (the module-scoped mini run)
from test_results import samples


def test_registry_is_explicit_lazy_and_complete():
    assert {"fps", "regression", "refine", "peers", "profile"} <= set(kinds.names())
    for n in kinds.names():
        k = kinds.get(n)
        assert isinstance(k, base.Kind) and k.name == n and kinds.get(n) is k
    assert [k.name for k in kinds.every()] == kinds.names()
    with pytest.raises(RtbenchError, match="unknown kind 'nope'; valid: fps, "):
        kinds.get("nope")
    with pytest.raises(RtbenchError, match="no kind given"):
        kinds.get(None)


def test_protocol_defaults_do_nothing():
    class Minimal(base.Kind):
        name = "minimal"

        def measure(self, ctx):
            return {}

    k = Minimal()
    assert k.tables(None) == {} and k.figures(None, {}, None) == {} and k.sections(None, {}, {}) == []
    assert k.failed({}) == [] and k.cost == 1.0 and not k.once
    assert k.plan_backends({"backends": ["numba"]}, ["embree", "numba"]) == (["numba"], None)
    assert k.plan_backends({}, ["embree", "numba"]) == (["embree", "numba"], None)


def test_regression_needs_the_reference_and_fails_below_thresholds():
    reg = kinds.get("regression")
    assert reg.plan_backends({}, ["numba"])[0] == [] and "reference backend" in reg.plan_backends({}, ["numba"])[1]
    assert reg.plan_backends({}, ["embree", "numba"]) == (["numba"], None)
    df = pd.DataFrame([{"backend": "numba", "scene": "cow", "width": 8, "height": 8, "passed": False, "failures": "hits"},
                       {"backend": "cuda", "scene": "cow", "width": 8, "height": 8, "passed": True, "failures": ""}])
    assert reg.failed({"regression": df.assign(experiment="embree-regression")}) == ["embree-regression: numba cow 8x8: hits"]
    assert reg.once and kinds.get("profile").once and not kinds.get("fps").once


def test_table_a1_is_the_thesis_shape_beside_the_thesis():
    rows = [("a1-planes", "numba", f"plane:{n}", n, w, h, [1e3 / fps] * 3)
            for n, fps0 in ((8, 200.0), (32, 100.0)) for (w, h), fps in (((320, 240), fps0), ((640, 480), fps0 / 4))]
    th = pd.DataFrame({"320x240": [162.99, 113.79], "640x480": [45.09, 30.86]}, index=pd.Index([8, 32], name="triangles"))
    t = thesis.table_a1(results.summarize(samples(rows)), "numba", th)
    assert list(t.index) == [8, 32]
    assert list(t.columns) == ["320x240", "320x240 thesis", "320x240 speed-up", "640x480", "640x480 thesis", "640x480 speed-up"]
    assert t.loc[8, "320x240"] == pytest.approx(200.0)
    assert t.loc[32, "640x480 speed-up"] == pytest.approx(25.0 / 30.86)


def test_table_a2_and_5_1_camera_usable():
    rows = [("a2-objects", "numba", sc, tri, w, h, [1e3 / fps] * 3)
            for sc, tri, f in (("sphere", 720, 40.0), ("cow", 5804, 12.0))
            for (w, h), fps in (((320, 240), f), ((640, 480), f / 2), ((1024, 768), f / 4))]
    s = results.summarize(samples(rows))
    th = thesis.thesis_tables()
    a2 = thesis.table_a2(s, "numba", th.get("a2"))
    assert list(a2.index) == ["320x240", "640x480", "1024x768"] and a2.loc["640x480", "pixels"] == 307200
    t = thesis.table_5_1(s, "numba", th.get("5.1"))
    assert t.loc["320x240", "cow_camera_usable"] == "yes"  # 12 FPS
    assert t.loc["640x480", "cow_camera_usable"] == "no"  # 6 FPS
    assert t.loc["640x480", "sphere_camera_usable"] == "yes"  # 20 FPS
    if th:
        assert t.loc["320x240", "cow_fps thesis"] == 12 and "cow_fps speed-up" in a2.columns


def test_thesis_tables_found_and_typed():
    th = thesis.thesis_tables()  # shipped in rtbench/thesis_data: always there
    assert th, "the thesis's tables ship with the package"
    assert th["a1"].loc[8, "320x240"] == pytest.approx(162.99)
    assert np.isnan(th["a1"].loc[32768, "640x480"])
    assert th["a2"].loc["1680x1050", "cow_fps"] == pytest.approx(1.33)


def test_rays_table_beside_fps():
    df = samples([("a2-objects", "numba", "cow", 5804, 64, 48, [2.0, 4.0, 3.0])])
    t = thesis.table_rays(results.summarize(df), "a2-objects")
    r = t.iloc[0]
    assert r.resolution == "64x48" and r.fps == pytest.approx(1e3 / 3) and r.mrays_per_s == pytest.approx(64 * 48 / 3e-3 / 1e6)
    assert r.spread_pct == pytest.approx(100 * (3.5 - 2.5) / 3)


def test_render_figure_prefers_the_gpu_backends(run, tmp_path):
    assert thesis.render_backend(run) == "numba"
    (run / "renders" / "cuda-thesis__cow__32x24.png").write_bytes((run / "renders" / "numba__cow__32x24.png").read_bytes())
    try:
        assert thesis.render_backend(run) == "cuda-thesis"
    finally:
        (run / "renders" / "cuda-thesis__cow__32x24.png").unlink()


def test_fig_5_1_draws_the_thesis_dashed(run, tmp_path):
    import matplotlib.pyplot as plt

    summary = pd.read_csv(run / "summary.csv", dtype={"block": str})
    th = pd.DataFrame({"32x24": [100.0, 90.0]}, index=pd.Index([8, 32], name="triangles"))
    calls = []
    real = plt.Axes.plot

    def spy(self, *a, **k):
        calls.append(a[2] if len(a) > 2 else "")
        return real(self, *a, **k)

    plt.Axes.plot = spy
    try:
        assert thesis.fig_5_1(summary, "numba", th, tmp_path / "f.png").is_file()
    finally:
        plt.Axes.plot = real
    assert calls.count("s--") == 1 and calls.count("o-") == 2  # thesis line only where it measured


def test_block_size_chart(tmp_path):
    bs = pd.DataFrame({"backend": ["cuda-thesis"] * 2, "block": ["16x16", "8x8"], "frame_ms_median": [1.0, 1.2],
                       "frame_ms_q1": [0.9, 1.1], "frame_ms_q3": [1.1, 1.3], "fps": [1000, 833]})
    assert thesis.fig_block_size(bs, tmp_path / "b.png").is_file()
    assert thesis.fig_block_size(None, tmp_path / "c.png") is None


def test_peers_and_scaling_charts(tmp_path):
    rows = [{"backend": b, "scene": s, "triangles": n, "width": 64, "height": 48, "fps": f, "frame_ms": 1e3 / f,
             "build_ms": 0.01 * n, "mem_bytes": 100.0 * n}
            for b, f in (("cuda", 900.0), ("warp", 300.0)) for s, n in (("plane:8", 8), ("plane:32", 32), ("cow", 5804))]
    df = pd.DataFrame(rows)
    for fn, name in ((peers.fig_peers, "p.png"), (peers.fig_scaling, "s.png")):
        p = fn(df, tmp_path / name)
        assert p.is_file() and Image.open(p).size[0] > 400
        assert fn(None, tmp_path / ("none-" + name)) is None
    # CPU backends measure no memory (0): that panel is left out, not drawn on an empty log axis
    assert peers.fig_scaling(df.assign(mem_bytes=0.0), tmp_path / "s2.png").is_file()
    assert peers.fig_scaling(df.assign(mem_bytes=0.0, build_ms=0.0, frame_ms=0.0), tmp_path / "s3.png") is None


def test_refine_chart(tmp_path):
    rf = pd.DataFrame([{"backend": "numba", "scene": "cow", "width": 64, "height": 48, "step": st,
                        "ray_fraction": 1 / st, "psnr_db": 60 - st, "speedup": 1 + st / 10} for st in (2, 4, 8)])
    assert refine.fig_refine(rf, tmp_path / "r.png").is_file()
    assert refine.fig_refine(rf.drop(columns="psnr_db"), tmp_path / "s.png") is None


TOY = '''
from rtbench.core.camera import frame
from rtbench.kinds.base import Kind
from rtbench.section import Section


class Toy(Kind):
    name = "toy"

    def measure(self, ctx):
        c = ctx.cell
        fr = ctx.backend.render(ctx.prepared(), frame(ctx.scene, c.width, c.height), c.width, c.height)
        return {"toy": [{"experiment": c.experiment, "backend": ctx.backend.name, "scene": c.scene,
                         "frame_ms": fr.timings["frame_ms"]}]}

    def tables(self, run):
        t = run.frames.get("toy")
        return {} if t is None else {"toy_per_backend": t.groupby("backend", as_index=False).frame_ms.median()}

    def sections(self, run, tables, figures):
        s = Section("A toy kind", "toy")
        s.table("toy_per_backend", tables.get("toy_per_backend"), "Toy: median frame time per backend")
        return [s]
'''


def test_a_kind_is_one_module_one_registry_line_and_one_toml(tmp_path, monkeypatch):
    """docs/extending.md: a kind of its own, run and reported through the CLI."""
    import sys

    from rtbench.cli import main

    (tmp_path / "toy_kind.py").write_text(TOY, encoding="utf-8")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(kinds.REGISTRY, "toy", "toy_kind:Toy")
    monkeypatch.delitem(sys.modules, "toy_kind", raising=False)
    exp = tmp_path / "toy.toml"
    exp.write_text('kind = "toy"\nscenes = ["sphere", "plane:8"]\nresolutions = ["16x12"]\nrepeats = 1\n', encoding="utf-8")
    out = tmp_path / "run"
    try:
        assert main(["run", str(exp), "--backends", "numba,embree", "--out", str(out)]) == 0
        t = pd.read_csv(out / "toy.csv")
        assert len(t) == 4 and set(t.backend) == {"numba", "embree"} and (t.frame_ms > 0).all()
        assert set(pd.read_csv(out / "toy_per_backend.csv").backend) == {"numba", "embree"}
        assert main(["report", str(out), "--html", "--out-dir", str(tmp_path / "rep")]) == 0
        html = (tmp_path / "rep" / "run.html").read_text(encoding="utf-8")
        assert '<h2 id="toy">A toy kind</h2>' in html and 'id="table-toy_per_backend"' in html
        assert 'id="table-toy"' in html  # the cells' own table, under More tables
    finally:
        kinds._loaded.pop("toy", None)
