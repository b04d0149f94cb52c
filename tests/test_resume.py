"""Run folders under stress (issue 14.6-14.9, 14.11): cell files unique and short, only whole cell
files count as done, a resume never mixes conditions, path scenes render, a stopped run says so."""

from __future__ import annotations

import io
import json
import os
import signal

import pandas as pd
import pytest

from rtbench import kinds, outputs, results, runner
from rtbench.cells import MAX_KEY, Cell
from rtbench.cli import main
from rtbench.core.errors import RtbenchError

TINY = """
title = "tiny"
kind = "fps"
scenes = ["sphere", "plane:8"]
resolutions = ["32x24"]
warmup = 0
repeats = 2
"""

ONE = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"
TWO = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\nf 2 4 3\n"


def tiny(tmp_path, text=TINY, name="tiny"):
    p = tmp_path / f"{name}.toml"
    p.write_text(text)
    return str(p)


def run(names, out, **kw):
    kw.setdefault("stream", io.StringIO())
    kw.setdefault("backends", "numba")
    s = runner.run(names, out, **kw)
    outputs.make(out)
    return s


def test_scenes_differing_only_in_punctuation_get_their_own_cells_and_renders(tmp_path):
    """'a b.obj' and 'a_b.obj' once shared one cell file (the second overwrote the first while the
    run said both were measured); an .obj path scene's render named a file under a missing folder."""
    (tmp_path / "a b.obj").write_text(ONE)
    (tmp_path / "a_b.obj").write_text(TWO)
    scenes = [str(tmp_path / "a b.obj"), str(tmp_path / "a_b.obj")]
    exp = tiny(tmp_path, f'kind = "fps"\nscenes = {json.dumps(scenes)}\nresolutions = ["32x24"]\n'
                         'renders = ["32x24"]\nwarmup = 0\nrepeats = 2\n', "paths")
    out = tmp_path / "run"
    s = run([exp], out)
    assert s["ran"] == 2 and not s["failures"], s["failures"]
    assert len(list((out / "cells").glob("*.json"))) == 2
    df = pd.read_csv(out / "samples.csv")
    assert sorted(df.groupby("scene").triangles.first()) == [1, 2]  # both meshes measured, apart
    pngs = sorted(p.name for p in (out / "renders").glob("*.png"))
    assert len(pngs) == 2 and all("/" not in n for n in pngs), pngs


def test_cell_keys_are_unique_and_short_for_any_scene_path(tmp_path):
    long = "/".join(["d" * 120] * 6) + "/m.obj"
    a = Cell("e", "fps", "numba", long, 64, 48)
    b = Cell("e", "fps", "numba", long.replace("m.obj", "m_obj"), 64, 48)
    for c in (a, b):
        assert len((c.key + ".json").encode()) <= MAX_KEY + 5 < 255
    assert a.key != b.key
    assert Cell("e", "fps", "numba", "x y.obj", 8, 8).key != Cell("e", "fps", "numba", "x_y.obj", 8, 8).key
    # and a run with such a path goes through (the key once passed 255 bytes and stopped the run)
    deep = tmp_path.joinpath(*["d" * 100] * 3)
    deep.mkdir(parents=True)
    (deep / ("m" * 100 + ".obj")).write_text(ONE)
    scene = str(deep / ("m" * 100 + ".obj"))
    exp = tiny(tmp_path, f'kind = "fps"\nscenes = ["{scene}"]\nresolutions = ["16x12"]\nwarmup = 0\nrepeats = 1\n', "deep")
    s = run([exp], tmp_path / "run")
    assert s["ran"] == 1 and not s["failures"], s["failures"]


@pytest.mark.parametrize("damage", ["truncated", "empty", "no-samples", "not-an-object"])
def test_a_cell_file_that_is_not_a_whole_record_is_measured_again(tmp_path, damage):
    exp = tiny(tmp_path)
    out = tmp_path / "run"
    run([exp], out)
    victim = sorted((out / "cells").glob("*.json"))[0]
    text = victim.read_text()
    victim.write_text({"truncated": text[: len(text) // 2], "empty": "", "not-an-object": "[]",
                       "no-samples": json.dumps({**json.loads(text), "tables": {"samples": []}})}[damage])
    err = io.StringIO()
    s = run([exp], out, stream=err)
    assert s["kept"] == 1 and s["ran"] == 1, "a damaged cell is not done"
    assert "not a whole valid record" in err.getvalue() and victim.name in err.getvalue()
    assert victim.with_name(victim.name + ".corrupt").is_file(), "the damaged file is kept aside"
    assert len(pd.read_csv(out / "samples.csv")) == 2 * 2, "every cell's samples are in the tables"


def test_resume_refuses_another_builder(tmp_path):
    exp = tiny(tmp_path)
    run([exp], tmp_path / "run", builder="binned")
    with pytest.raises(RtbenchError, match="was run with --builder binned; resume it with the same"):
        run([exp], tmp_path / "run", builder="thesis")


def test_resume_refuses_another_machine(tmp_path):
    """A run measured on one card resumed on another would mix two machines' timings in a table."""
    exp = tiny(tmp_path)
    out = tmp_path / "run"
    run([exp], out)
    meta = json.loads((out / "metadata.json").read_text())
    assert run([exp], out)["kept"] == 2, "the same machine resumes"
    meta["machine"]["gpu"] = {"gpu": "NVIDIA H100 80GB HBM3"}
    meta["machine"]["label"] = "GPU: NVIDIA H100 80GB HBM3 (CPU: elsewhere, 16 cores)"
    (out / "metadata.json").write_text(json.dumps(meta))
    with pytest.raises(RtbenchError, match=r"was measured on GPU: NVIDIA H100 80GB HBM3 .*this machine is .*"
                                           r"resume it on that machine, or choose another --out"):
        run([exp], out)


def test_resume_refuses_an_edited_experiment_file(tmp_path):
    exp = tiny(tmp_path)
    out = tmp_path / "run"
    run([exp], out)
    (tmp_path / "tiny.toml").write_text(TINY.replace("repeats = 2", "repeats = 3"))
    with pytest.raises(RtbenchError, match=r"experiment 'tiny' is not the one this folder measured .*was edited"):
        run([exp], out)
    # a comment or reformatting is not a change of the experiment
    (tmp_path / "tiny.toml").write_text("# same experiment\n" + TINY)
    assert run([exp], out)["kept"] == 2


def test_resume_refuses_another_file_of_the_same_experiment_name(tmp_path):
    out = tmp_path / "run"
    run([tiny(tmp_path)], out)
    other = tmp_path / "elsewhere"
    other.mkdir()
    with pytest.raises(RtbenchError, match=r"experiment 'tiny' is not the one .*now from .*elsewhere"):
        run([tiny(other, TINY.replace('"plane:8"', '"plane:32"'))], out)


def test_a_stopped_run_says_incomplete_and_how_to_resume(tmp_path, monkeypatch, capsys):
    exp = tiny(tmp_path, TINY.replace('resolutions = ["32x24"]', 'resolutions = ["32x24", "16x12"]'))
    out = tmp_path / "run"
    real = kinds.get("fps").measure
    calls = {"n": 0}

    def stops_on_third(ctx):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(ctx)

    monkeypatch.setattr(kinds.get("fps"), "measure", stops_on_third)
    rc = main(["run", exp, "--backends", "numba", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 130
    assert "incomplete, 2 of 4 cells done" in err[-1] and "resume with the same command: rtbench run" in err[-1]
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["status"] == "stopped" and meta["cells_done"] == 2 and meta["cells_planned"] == 4
    status = results.run_status(out, meta)
    assert status.startswith("incomplete: 2 of 4 cells (stopped); resume with the same command: rtbench run")
    assert main(["report", str(out), "--out-dir", str(tmp_path / "rep"), "--html"]) == 0
    assert "This run is incomplete: 2 of 4 cells (stopped)" in (tmp_path / "rep" / "run.html").read_text()
    monkeypatch.setattr(kinds.get("fps"), "measure", real)
    assert main(["run", exp, "--backends", "numba", "--out", str(out)]) == 0
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["status"] == "complete" and results.run_status(out, meta) is None


def test_sigterm_stops_like_ctrl_c_with_the_metadata_written(tmp_path, monkeypatch):
    real = kinds.get("fps").measure
    calls = {"n": 0}

    def terminated_on_second(ctx):
        calls["n"] += 1
        if calls["n"] == 2:
            os.kill(os.getpid(), signal.SIGTERM)
        return real(ctx)

    monkeypatch.setattr(kinds.get("fps"), "measure", terminated_on_second)
    out = tmp_path / "run"
    with pytest.raises(runner.RunStopped, match="incomplete, 1 of 2 cells done"):
        run([tiny(tmp_path)], out)
    assert json.loads((out / "metadata.json").read_text())["status"] == "stopped"
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL or callable(signal.getsignal(signal.SIGTERM))


def test_a_killed_run_is_incomplete_in_its_metadata(tmp_path):
    """SIGKILL leaves no chance to write anything: the metadata written at the start (planned
    cells, no end) is enough to say 'incomplete' and how to resume."""
    exp = tiny(tmp_path)
    out = tmp_path / "run"
    run([exp], out, argv=["rtbench", "run", exp, "--out", str(out)])
    meta = json.loads((out / "metadata.json").read_text())
    sorted((out / "cells").glob("*.json"))[0].unlink()
    meta["end"], meta["status"] = None, "running"
    assert results.run_status(out, meta) == (f"incomplete: 1 of 2 cells (killed, or still running); "
                                             f"resume with the same command: rtbench run {exp} --out {out}")
