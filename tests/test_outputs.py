"""rtbench.outputs: a run folder's tables and figures made from its cells by every kind."""

from __future__ import annotations

import io

import pytest
from PIL import Image

from rtbench import outputs, runner
from rtbench.kinds import thesis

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
    return mini_run(tmp_path_factory.mktemp("outputs"), models_dir)


def test_every_figure_is_made(run):
    tables, figs = outputs.make(run)
    for name in ("fig_5_1_numba", "fig_5_1_embree", "fig_5_4", "fig_5_2", "fig_5_3", "fig_flop_budget"):
        assert name in figs, name
        im = Image.open(figs[name])
        assert im.format == "PNG" and im.size[0] > 300
    assert "fig_block_size" not in figs  # no CUDA backend: not measured, no empty chart
    for name in ("samples", "summary", "regression", "table_a1_numba", "table_5_1_embree", "flop_budget"):
        assert name in tables and (run / f"{name}.csv").is_file(), name
    assert tables["table_a1_numba"].index.name == "triangles"  # as read back from its CSV


def test_a_figure_that_fails_is_skipped_with_a_warning(run, monkeypatch, capsys):
    def broken(*a, **k):
        raise ValueError("Data cannot be log-scaled")

    monkeypatch.setattr(thesis, "fig_flop_budget", broken)
    _, figs = outputs.make(run)
    assert "fig_flop_budget" not in figs and "fig_5_4" in figs
    assert "fig_flop_budget not drawn: ValueError" in capsys.readouterr().err


def test_not_a_run_folder_draws_nothing(tmp_path):
    assert outputs.make(tmp_path)[1] == {}
