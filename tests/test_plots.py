"""The figures: every one the run's data allows, valid PNGs, thesis lines drawn."""

from __future__ import annotations

import io

import pandas as pd
import pytest
from PIL import Image

from rtbench import outputs, plots, runner

MINI = {
    "a1-planes": 'kind = "fps"\nscenes = ["plane:8", "plane:32"]\nresolutions = ["32x24", "64x48"]\nrepeats = 2\n',
    "a2-objects": 'kind = "fps"\nscenes = ["sphere", "cow"]\nresolutions = ["32x24", "64x48"]\n'
                  'renders = ["32x24", "64x48"]\nrepeats = 2\n',
    "flop-budget": 'kind = "fps"\nscenes = ["cow"]\nresolutions = ["96x54"]\nrepeats = 2\n',
    "embree-regression": 'kind = "regression"\nscenes = ["sphere", "plane:32"]\nresolutions = ["32x24"]\nrepeats = 1\n',
    "all": 'include = ["a1-planes", "a2-objects", "flop-budget", "embree-regression"]\n',
}


def mini_run(tmp, models_dir):
    """A run of every experiment shaped like the real ones, at toy sizes (a few seconds)."""
    for name, text in MINI.items():
        (tmp / f"{name}.toml").write_text(text)
    out = tmp / "mini"
    runner.run([str(tmp / "all.toml")], out, backends="numba,embree", models_dir=models_dir,
               argv=["rtbench", "run", "all"], stream=io.StringIO())
    outputs.make(out)
    return out


@pytest.fixture(scope="module")
def run(tmp_path_factory, models_dir):
    return mini_run(tmp_path_factory.mktemp("plots"), models_dir)


def test_every_figure_is_made(run):
    figs = plots.write_all(run)
    for name in ("fig_5_1_numba", "fig_5_1_embree", "fig_5_4", "fig_5_2", "fig_5_3", "fig_flop_budget"):
        assert name in figs, name
        im = Image.open(figs[name])
        assert im.format == "PNG" and im.size[0] > 300
    assert "fig_block_size" not in figs  # no CUDA backend: not measured, no empty chart


def test_render_figure_prefers_the_gpu_backends(run, tmp_path):
    assert plots.render_backend(run) == "numba"
    (run / "renders" / "cuda-thesis__cow__32x24.png").write_bytes((run / "renders" / "numba__cow__32x24.png").read_bytes())
    try:
        assert plots.render_backend(run) == "cuda-thesis"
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
        assert plots.fig_5_1(summary, "numba", th, tmp_path / "f.png").is_file()
    finally:
        plt.Axes.plot = real
    assert calls.count("s--") == 1 and calls.count("o-") == 2  # thesis line only where it measured


def test_block_size_chart(tmp_path):
    bs = pd.DataFrame({"backend": ["cuda-thesis"] * 2, "block": ["16x16", "8x8"], "frame_ms_median": [1.0, 1.2],
                       "frame_ms_q1": [0.9, 1.1], "frame_ms_q3": [1.1, 1.3], "fps": [1000, 833]})
    assert plots.fig_block_size(bs, tmp_path / "b.png").is_file()
    assert plots.fig_block_size(None, tmp_path / "c.png") is None
    assert plots.write_all(tmp_path) == {}  # not a run folder: nothing to draw


def test_peers_and_scaling_charts(tmp_path):
    rows = [{"backend": b, "scene": s, "triangles": n, "width": 64, "height": 48, "fps": f, "frame_ms": 1e3 / f,
             "build_ms": 0.01 * n, "mem_bytes": 100.0 * n}
            for b, f in (("cuda", 900.0), ("warp", 300.0)) for s, n in (("plane:8", 8), ("plane:32", 32), ("cow", 5804))]
    df = pd.DataFrame(rows)
    for fn, name in ((plots.fig_peers, "p.png"), (plots.fig_scaling, "s.png")):
        p = fn(df, tmp_path / name)
        assert p.is_file() and Image.open(p).size[0] > 400
        assert fn(None, tmp_path / ("none-" + name)) is None
    # CPU backends measure no memory (0): that panel is left out, not drawn on an empty log axis
    assert plots.fig_scaling(df.assign(mem_bytes=0.0), tmp_path / "s2.png").is_file()
    assert plots.fig_scaling(df.assign(mem_bytes=0.0, build_ms=0.0, frame_ms=0.0), tmp_path / "s3.png") is None


def test_a_figure_that_fails_is_skipped_with_a_warning(run, monkeypatch, capsys):
    def broken(*a, **k):
        raise ValueError("Data cannot be log-scaled")

    monkeypatch.setattr(plots, "fig_flop_budget", broken)
    figs = plots.write_all(run)
    assert "fig_flop_budget" not in figs and "fig_5_4" in figs
    assert "fig_flop_budget not drawn: ValueError" in capsys.readouterr().err


def test_refine_chart(tmp_path):
    rf = pd.DataFrame([{"backend": "numba", "scene": "cow", "width": 64, "height": 48, "step": st,
                        "ray_fraction": 1 / st, "psnr_db": 60 - st, "speedup": 1 + st / 10} for st in (2, 4, 8)])
    assert plots.fig_refine(rf, tmp_path / "r.png").is_file()
    assert plots.fig_refine(rf.drop(columns="psnr_db"), tmp_path / "s.png") is None
