"""The runner: experiments expanded into cells, resume, lock, atomic files, progress."""

from __future__ import annotations

import io
import json

import pandas as pd
import pytest

from rtbench import experiments as exps
from rtbench import kinds, outputs, runner
from rtbench.cli import main
from rtbench.core.errors import RtbenchError

TINY = """
title = "tiny"
kind = "fps"
scenes = ["sphere", "plane:8"]
resolutions = ["32x24", "48x32"]
renders = ["48x32"]
warmup = 1
repeats = 2
[quick]
repeats = 1
"""


def run(names, out, **kw):
    """What `rtbench run` does: measure (the runner), then the tables and figures from the cells."""
    s = runner.run(names, out, **kw)
    outputs.make(out)
    return s


def tiny(tmp_path, text=TINY, name="tiny"):
    p = tmp_path / f"{name}.toml"
    p.write_text(text)
    return str(p)


def test_every_shipped_experiment_loads_and_all_expands():
    names = exps.names()
    for n in ("a1-planes", "a2-objects", "flop-budget", "block-size", "embree-regression", "all"):
        assert n in names
    members = [s["name"] for s in exps.expand(["all"])]
    assert members == ["a1-planes", "a2-objects", "flop-budget", "block-size", "embree-regression", "peers", "scaling", "profile",
                       "refine", "big-scenes", "interactive", "effects"]
    full, quick = exps.load("a1-planes"), exps.load("a1-planes", quick=True)
    assert "plane:8388608" in full["scenes"] and "plane:8388608" not in quick["scenes"]
    assert quick["repeats"] < full["repeats"]


def test_unknown_experiment_and_bad_file_are_one_line(tmp_path):
    with pytest.raises(RtbenchError, match="unknown experiment 'nope'; valid: .*a1-planes"):
        exps.load("nope")
    bad = tmp_path / "bad.toml"
    bad.write_text("kind = [")
    with pytest.raises(RtbenchError, match="bad.toml"):
        exps.load(str(bad))
    with pytest.raises(RtbenchError, match="unknown kind"):
        runner.plan([tiny(tmp_path, 'kind = "nope"\nscenes=["sphere"]\nresolutions=["8x8"]', "k")], ["numba"])


def test_plan_axes_backend_filters_and_notes(models_dir):
    cells, notes = runner.plan(["a2-objects"], ["embree", "numba"], quick=True)
    assert len(cells) == 2 * 5 * 2
    assert sum(c.render for c in cells) == 2 * 3 * 2  # Figures 5.2/5.3 resolutions
    cells, notes = runner.plan(["block-size"], ["embree", "numba"])
    assert cells == [] and "block-size: skipped" in notes[0] and "cuda-thesis" in notes[0]
    cells, _ = runner.plan(["embree-regression"], ["embree", "numba"], quick=True, models_dir=models_dir)
    assert {c.backend for c in cells} == {"numba"}  # never Embree against itself
    assert "stanford-bunny" in {c.scene for c in cells}  # models:* = every model found
    cells, notes = runner.plan(["embree-regression"], ["numba"])
    assert cells == [] and "needs the reference" in notes[0]
    cells, _ = runner.plan(["a2-objects"], ["numba"], repeats=7)
    assert {c.repeats for c in cells} == {7}
    scaling, _ = runner.plan(["scaling"], ["embree", "numba"], models_dir=models_dir)
    cells, _ = runner.plan(["all"], ["embree", "numba"], models_dir=models_dir)
    # peers needs a GPU backend: no cells here
    refine = [c for c in cells if c.experiment == "refine"]  # 3 scenes x 2 resolutions x 2 backends
    big = [c for c in cells if c.experiment == "big-scenes"]  # issue 18: 12 scenes x 2 backends
    assert len(big) == 12 * 2
    interactive = [c for c in cells if c.experiment == "interactive"]  # issue 19: 2 scenes x 5 resolutions x 2
    assert len(interactive) == 2 * 5 * 2
    effects = [c for c in cells if c.experiment == "effects"]  # issue 17: 3 scenes x 3 resolutions x 2
    assert len(effects) == 3 * 3 * 2
    assert len({c.key for c in cells}) == len(cells) == (11 * 5 * 2 + 2 * 5 * 2 + 2 + 8 * 2 + len(scaling) + len(refine)
                                                         + len(big) + len(interactive) + len(effects))
    assert len(refine) == 3 * 2 * 2


def test_unknown_backend_and_skipped_backends():
    with pytest.raises(RtbenchError, match="unknown backend 'vulkan'"):
        runner.resolve_backends("numba,vulkan")
    usable, skipped = runner.resolve_backends("numba,embree,optix")
    assert usable[:2] == ["numba", "embree"]
    if "optix" not in usable:
        assert skipped["optix"]


def test_run_writes_samples_metadata_and_resumes(tmp_path):
    exp = tiny(tmp_path)
    out = tmp_path / "run"
    err = io.StringIO()
    s = run([exp], out, backends="numba,embree", argv=["rtbench", "run", "x"], stream=err)
    assert s["ran"] == 8 and s["kept"] == 0 and not s["failures"]
    df = pd.read_csv(out / "samples.csv")
    assert len(df) == 8 * 2
    for col in ("experiment", "backend", "scene", "triangles", "width", "height", "repeat", "frame_ms", "rays",
                "gpu_ms", "build_ms", "end_to_end_ms", "rays_per_s", "fps", "nodes_visited", "hits"):
        assert col in df.columns
    assert ((df.fps * df.frame_ms / 1e3) - 1).abs().max() < 1e-5
    assert df[df.backend == "numba"].nodes_visited.notna().all()
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["schema_version"] == 1 and meta["end"] and meta["machine"]["cores"] >= 1
    assert meta["versions"]["numpy"] and "commit" in meta["git"] and meta["command"] == "rtbench run x"
    assert meta["backend_info"]["numba"]["threads"] >= 1 and "embreex" in meta["backend_info"]["embree"]
    assert (out / "renders" / "numba__sphere__48x32.png").is_file()
    assert "8/8 cells" in err.getvalue() and "left" in err.getvalue()
    # Resume: everything kept; one cell lost -> only that one runs again.
    s = run([exp], out, backends="numba,embree", stream=io.StringIO())
    assert s["kept"] == 8 and s["ran"] == 0
    victim = sorted((out / "cells").glob("*.json"))[0]
    victim.unlink()
    s = run([exp], out, backends="numba,embree", stream=io.StringIO())
    assert s["kept"] == 7 and s["ran"] == 1
    assert len(pd.read_csv(out / "samples.csv")) == 16
    assert len(json.loads((out / "metadata.json").read_text())["invocations"]) == 3
    # Other settings into the same folder would mix cells of different meaning: refused.
    with pytest.raises(RtbenchError, match="was run with no --quick; resume it with the same"):
        run([exp], out, backends="numba", quick=True, stream=io.StringIO())


def test_unavailable_backends_are_listed_as_skipped(tmp_path):
    from rtbench import tracers
    missing = [n for n in tracers.names() if tracers.availability(n)]
    if not missing:
        pytest.skip("every backend is available here")
    err = io.StringIO()
    s = run([tiny(tmp_path)], tmp_path / "run", backends=f"numba,{missing[0]}", quick=True, stream=err)
    assert f"skipped backend {missing[0]}: " in err.getvalue() and missing[0] in s["skipped"]
    meta = json.loads((tmp_path / "run" / "metadata.json").read_text())
    assert meta["skipped_backends"][missing[0]] and meta["backends"] == ["numba"]


def test_second_run_into_the_same_folder_refuses(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    with runner.RunLock(out):
        with pytest.raises(RtbenchError, match="another rtbench run .*pid .* is writing into this folder"):
            run([tiny(tmp_path)], out, backends="numba", stream=io.StringIO())
    s = run([tiny(tmp_path)], out, backends="numba", quick=True, stream=io.StringIO())  # lock released
    assert s["ran"] == 4


def test_killed_run_leaves_only_whole_files_and_resumes(tmp_path, monkeypatch):
    out = tmp_path / "run"
    calls = {"n": 0}
    real = kinds.get("fps").measure

    def dies_on_third(ctx):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(ctx)

    monkeypatch.setattr(kinds.get("fps"), "measure", dies_on_third)
    with pytest.raises(KeyboardInterrupt):
        run([tiny(tmp_path)], out, backends="numba", quick=True, stream=io.StringIO())
    assert len(list((out / "cells").glob("*.json"))) == 2
    assert not [p for p in out.rglob("*") if p.name.endswith(".tmp")]
    outputs.make(out)  # the tables of the cells a killed run finished
    assert len(pd.read_csv(out / "samples.csv")) == 2
    monkeypatch.setattr(kinds.get("fps"), "measure", real)
    s = run([tiny(tmp_path)], out, backends="numba", quick=True, stream=io.StringIO())
    assert s["kept"] == 2 and s["ran"] == 2


def test_failed_cell_is_recorded_and_run_goes_on(tmp_path):
    # a scene that fails when its cell loads it (a bad spec is refused before the run: test_experiments)
    missing = tmp_path / "gone.obj"
    exp = tiny(tmp_path, f'kind = "fps"\nscenes = ["{missing}", "sphere"]\nresolutions = ["16x16"]\nrepeats = 1', "bad")
    s = run([exp], tmp_path / "run", backends="numba", stream=io.StringIO())
    assert s["ran"] == 1 and len(s["failures"]) == 1 and "gone.obj" in s["failures"][0]["error"]
    with pytest.raises(RtbenchError, match="1 cells failed"):
        runner.check(s)
    # A backend's crash (not an RtbenchError) fails only its cell, with type and message.
    real = kinds.get("fps").measure

    def crashes_on_sphere(ctx):
        if ctx.cell.scene == "sphere":
            raise ValueError("boom\nsecond line")
        return real(ctx)

    kinds.get("fps").measure = crashes_on_sphere
    try:
        exp2 = tiny(tmp_path, 'kind = "fps"\nscenes = ["sphere", "plane:8"]\nresolutions = ["16x16"]\nrepeats = 1', "crash")
        s = run([exp2], tmp_path / "run3", backends="numba", stream=io.StringIO())
    finally:
        kinds.get("fps").measure = real
    assert s["ran"] == 1 and s["failures"][0]["error"] == "ValueError: boom"
    # A block shape on a backend without one fails that cell, with the reason.
    exp = tiny(tmp_path, 'kind = "fps"\nscenes = ["sphere"]\nresolutions = ["16x16"]\nblocks = ["8x8"]\nrepeats = 1', "blk")
    s = run([exp], tmp_path / "run2", backends="numba", stream=io.StringIO())
    assert "no settable block shape" in s["failures"][0]["error"]


def test_bad_run_arguments_are_one_line(tmp_path):
    exp = tiny(tmp_path)
    with pytest.raises(RtbenchError, match="unknown BVH builder 'nope'"):
        run([exp], tmp_path / "a", backends="numba", builder="nope", stream=io.StringIO())
    with pytest.raises(RtbenchError, match="no backend named"):
        run([exp], tmp_path / "a", backends=" , ", stream=io.StringIO())
    (tmp_path / "file").write_text("x")
    with pytest.raises(RtbenchError, match="not a folder"):
        run([exp], tmp_path / "file", backends="numba", stream=io.StringIO())
    assert not (tmp_path / "a").exists()  # nothing written for a refused run


def test_progress_line():
    cells = [runner.Cell("e", "fps", "numba", "sphere", 10, 10) for _ in range(4)]
    p = runner.Progress(cells, io.StringIO())
    assert "0/4 cells" in p.line("x") and "~? left" in p.line("x")
    p.step(cells[0])
    assert "1/4 cells" in p.line("now") and "| now" in p.line("now")


def test_cli_run_and_regression(tmp_path, capsys):
    exp = tiny(tmp_path, 'kind = "regression"\nscenes = ["sphere"]\nresolutions = ["32x24"]\nrepeats = 1', "reg")
    out = tmp_path / "r"
    assert main(["run", exp, "--backends", "numba,embree", "--out", str(out)]) == 0
    reg = pd.read_csv(out / "regression.csv")
    assert len(reg) == 1 and bool(reg.passed[0]) and reg.speed_ratio[0] > 0
    # the watertightness column: numba must not leak; Embree's count stands beside it
    assert reg.edge_rays[0] > 4000 and reg.edge_leaks[0] == 0 and reg.ref_edge_leaks[0] >= 0
    assert "1 cells measured" in capsys.readouterr().out
    assert main(["run", "nope", "--out", str(out)]) == 2
    assert "unknown experiment" in capsys.readouterr().err


def test_cli_dry_run_lists_cells_and_writes_nothing(tmp_path, capsys):
    assert main(["run", "a2-objects", "--backends", "numba", "--quick", "--dry-run", "--out", str(tmp_path / "x")]) == 0
    out = capsys.readouterr().out
    assert "a2-objects" in out and "10 cells" in out and "60 frames" in out
    assert not (tmp_path / "x").exists()
    # a dry run checks what the run would: a bad builder is refused there too
    assert main(["run", "a2-objects", "--backends", "numba", "--builder", "nope", "--dry-run"]) == 2
    assert "unknown BVH builder 'nope'" in capsys.readouterr().err


def test_block_size_on_a_stand_in_gpu_backend(tmp_path, monkeypatch):
    """The block-size path end to end, without a GPU: a numba backend posing as cuda-thesis."""
    from rtbench import tracers
    from rtbench import results
    from rtbench.tracers.numba_cpu import NumbaBackend

    seen = []

    class FakeThesis(NumbaBackend):
        name, kind = "cuda-thesis", "gpu"
        block_shape = True

        def __init__(self):
            self.block = (16, 16)

        def render(self, prep, camera, width, height, rows=None):
            seen.append(self.block)
            return super().render(prep, camera, width, height, rows)

    monkeypatch.setitem(tracers._cache, "cuda-thesis", (FakeThesis, None))
    exp = tiny(tmp_path, 'kind = "fps"\nscenes = ["sphere"]\nresolutions = ["32x24"]\nbackends = ["cuda-thesis"]\n'
                         'blocks = ["8x8", "32x4"]\nwarmup = 1\nrepeats = 2', "block-size")
    out = tmp_path / "run"
    s = run([exp], out, backends="numba,cuda-thesis", stream=io.StringIO())
    assert s["ran"] == 2 and not s["failures"]
    assert seen == [(8, 8)] * 3 + [(32, 4)] * 3  # warm-up + repeats at each shape
    df = pd.read_csv(out / "samples.csv", dtype={"block": str})
    assert set(df.block) == {"8x8", "32x4"} and df.gpu_ms.notna().all() and (df.gpu_ms == df.frame_ms).all()
    bs = pd.read_csv(out / "table_block_size.csv", dtype={"block": str})
    assert set(bs.block) == {"8x8", "32x4"} and bs.vs_best.min() == 1.0
    assert (out / "figures" / "fig_block_size.png").is_file()
    assert results.read_json(out / "metadata.json")["backends"] == ["numba", "cuda-thesis"]


@pytest.mark.timeout(400)
def test_sigkill_at_random_moments_never_corrupts_and_resume_completes(tmp_path):
    """Issue 7: a run killed with SIGKILL (several times, at seeded random moments) leaves a
    readable folder, and the next run completes only the missing cells."""
    import os
    import random
    import signal
    import subprocess
    import sys
    import time

    exp = tiny(tmp_path, TINY.replace('["32x24", "48x32"]', '["32x24", "48x32", "64x48", "80x60", "96x72"]'), "kill")
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "rtbench.cli", "run", exp, "--backends", "numba", "--out", str(out)]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    rng = random.Random(7)
    for _ in range(3):
        p = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(rng.uniform(1.0, 4.0))
        p.send_signal(signal.SIGKILL)
        p.wait()
        for f in out.rglob("*.json"):
            json.loads(f.read_text())  # whole files only
        if (out / "samples.csv").exists():
            pd.read_csv(out / "samples.csv")
    done_before = len(list((out / "cells").glob("*.json"))) if (out / "cells").exists() else 0
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    cells = list((out / "cells").glob("*.json"))
    assert len(cells) == 2 * 5
    df = pd.read_csv(out / "samples.csv")
    assert len(df) == 2 * 5 * 2 and not df.duplicated(["scene", "width", "height", "repeat"]).any()
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["end"]
    assert done_before <= len(cells)


def test_rounds_interleave_every_cell_and_resume_per_round(tmp_path, monkeypatch):
    exp = tiny(tmp_path)
    cells, _ = runner.plan([exp], ["numba"], quick=True, rounds=3)
    base = [c.key for c in cells if c.round == 0]
    assert len(cells) == 3 * len(base) and len({c.key for c in cells}) == len(cells)
    # round-major: all cells, then all again
    assert [c.round for c in cells] == sorted(c.round for c in cells)
    stem = lambda k: k.rsplit("__", 1)[0]  # noqa: E731  (the key's end is a hash of the cell)
    assert [stem(c.key) for c in cells[len(base):2 * len(base)]] == [stem(k) + "__round1" for k in base]
    # a check (regression) is measured once, whatever the rounds
    reg, _ = runner.plan(["embree-regression"], ["embree", "numba"], quick=True, rounds=3)
    assert {c.round for c in reg} == {0}
    order = []
    real = kinds.get("fps").measure

    def spy(ctx):
        order.append((ctx.cell.round, ctx.cell.scene))
        return real(ctx)

    monkeypatch.setattr(kinds.get("fps"), "measure", spy)
    out = tmp_path / "run"
    s = run([exp], out, backends="numba", quick=True, rounds=2, stream=io.StringIO())
    assert s["ran"] == 8 and [r for r, _ in order] == [0] * 4 + [1] * 4
    df = pd.read_csv(out / "samples.csv")
    assert sorted(df["round"].unique()) == [0, 1] and len(df) == 8
    summ = pd.read_csv(out / "summary.csv")
    assert (summ.rounds == 2).all() and (summ.n == 2).all() and summ.round_spread_pct.notna().all()
    assert json.loads((out / "metadata.json").read_text())["rounds"] == 2
    # resume per round: a lost round-1 cell alone runs again; more rounds add rounds
    (out / "cells" / f"{cells[len(base)].key}.json").unlink()
    s = run([exp], out, backends="numba", quick=True, rounds=2, stream=io.StringIO())
    assert (s["kept"], s["ran"]) == (7, 1)
    s = run([exp], out, backends="numba", quick=True, rounds=3, stream=io.StringIO())
    assert (s["kept"], s["ran"]) == (8, 4)
    assert sorted(pd.read_csv(out / "samples.csv")["round"].unique()) == [0, 1, 2]
    with pytest.raises(RtbenchError, match="--rounds"):
        runner.prepare_run([exp], "numba", rounds=0)


def test_the_commit_is_recorded_per_cell_and_a_mixed_resume_says_so(tmp_path, monkeypatch):
    from rtbench import report, results

    exp = tiny(tmp_path)
    out = tmp_path / "run"
    monkeypatch.setenv("RTBENCH_COMMIT", "a" * 40)
    run([exp], out, backends="numba", quick=True, stream=io.StringIO())
    cells = sorted((out / "cells").glob("*.json"))
    assert {json.loads(p.read_text())["git"]["commit"] for p in cells} == {"a" * 40}
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["commits"] == {"a" * 40: 4} and not [n for n in meta["notes"] if "commits" in n]
    cells[0].unlink()
    monkeypatch.setenv("RTBENCH_COMMIT", "b" * 40)
    run([exp], out, backends="numba", quick=True, stream=io.StringIO())
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["commits"] == {"a" * 40: 3, "b" * 40: 1}
    assert [n for n in meta["notes"] if n.startswith(results.MIXED_COMMITS)] == [
        f"{results.MIXED_COMMITS} (a run resumed under other code): {'a' * 10} (3 cells), {'b' * 10} (1 cells)"]
    assert meta["invocations"][-1]["git"]["commit"] == "b" * 40
    (html,) = report.write_report(out, tmp_path / "rep", pdf=False)
    text = html.read_text()
    assert "Mixed code: cells measured under different commits" in text and "(mixed: a run resumed under other code)" in text
