"""Issue 14 round two (items 10, 12-14): what a hostile or unlucky user meets is one line on stderr
and a non-zero exit, never a traceback, a hang, a half-written file or a silent wrong result."""

from __future__ import annotations

import errno
import io
import json
import math
import os
import shutil
import stat
import subprocess
import sys
import weakref
from pathlib import Path

import pytest

from rtbench import outputs, results, runner
from rtbench.core import memory
from rtbench.core.errors import RtbenchError
from support import cli

TINY = """
title = "tiny"
kind = "fps"
scenes = ["sphere", "plane:8"]
resolutions = ["32x24"]
warmup = 0
repeats = 3
"""
TRI = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"




def one_line(rc, err, *words):
    assert rc not in (0, None), err
    assert "Traceback" not in err, err
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, err
    for w in words:
        assert w.lower() in lines[0].lower(), (w, lines[0])
    return lines[0]


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A small finished run folder (copied by the tests that damage it)."""
    d = tmp_path_factory.mktemp("runs")
    exp = d / "tiny.toml"
    exp.write_text(TINY)
    out = d / "run"
    runner.run([str(exp)], out, backends="numba", stream=io.StringIO(), argv=["rtbench", "run", str(exp)])
    outputs.make(out)
    return out


def copy_run(finished, tmp_path, name="run"):
    dst = tmp_path / name
    shutil.copytree(finished, dst)
    return dst


# ---------------------------------------------------------------- 12: environment and damaged folders

def test_render_out_under_a_regular_file(tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    rc, _, err = cli(["render", "--scene", "sphere", "--width", 8, "--height", 8, "--out", tmp_path / "file" / "x.png"], capsys)
    one_line(rc, err, "is a file, not a folder")


def test_a_full_disk_is_one_line(tmp_path, capsys, monkeypatch, finished):
    from PIL import Image

    def full(self, fp, *a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(Image.Image, "save", full)
    rc, _, err = cli(["render", "--scene", "sphere", "--width", 8, "--height", 8, "--out", tmp_path / "x.png"], capsys)
    one_line(rc, err, "x.png", "no space left")
    assert not list(tmp_path.iterdir()), "no half-written file"
    monkeypatch.undo()
    # anywhere else a write fails for want of space (the tables, the report): one line too
    run = copy_run(finished, tmp_path)

    def no_space(path, data):
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    monkeypatch.setattr(results, "atomic_write", no_space)
    rc, _, err = cli(["report", run, "--out-dir", tmp_path / "rep", "--html"], capsys)
    one_line(rc, err, "no space left on device", "the disk is full")


def test_report_out_dir_not_writable_and_read_only_run_folder(tmp_path, capsys, monkeypatch, finished):
    run = copy_run(finished, tmp_path)
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    (tmp_path / "afile").write_text("x")
    real_access = os.access
    if os.geteuid() == 0:  # root writes anywhere: the check is what is tested
        monkeypatch.setattr(os, "access", lambda p, m: False if Path(p) in (ro, run, run / "figures") else real_access(p, m))
    try:
        rc, _, err = cli(["report", run, "--out-dir", ro, "--html"], capsys)
        one_line(rc, err, str(ro), "not writable")
        rc, _, err = cli(["report", run, "--out-dir", tmp_path / "afile", "--html"], capsys)
        one_line(rc, err, "is a file")
        # a read-only run folder still reports elsewhere, from a copy; the folder is untouched
        for p in [run, *run.rglob("*")]:
            p.chmod(p.stat().st_mode & ~0o222)
        before = {p: p.stat().st_mtime_ns for p in run.rglob("*")}
        rc, out, err = cli(["report", run, "--out-dir", tmp_path / "rep", "--html"], capsys)
        assert rc == 0, err
        assert (tmp_path / "rep" / "run.html").is_file()
        assert {p: p.stat().st_mtime_ns for p in run.rglob("*")} == before
    finally:
        for p in [ro, run, *run.rglob("*")]:
            p.chmod(p.stat().st_mode | 0o700)


@pytest.mark.parametrize("content,why", [(b"[]", "a JSON object expected"), (b"null", "a JSON object expected"),
                                         (b"\xff\xfe not utf-8", "not UTF-8"),
                                         (b"{\"schema_version\": 1, \"invocations\": 3}", "'invocations' is not a list")])
def test_bad_metadata_is_one_line(tmp_path, capsys, finished, content, why):
    run = copy_run(finished, tmp_path)
    (run / "metadata.json").write_bytes(content)
    rc, _, err = cli(["report", run, "--out-dir", tmp_path / "rep", "--html"], capsys)
    one_line(rc, err, "metadata.json: ", why)
    exp = tmp_path / "tiny.toml"
    exp.write_text(TINY)
    rc, _, err = cli(["run", exp, "--backends", "numba", "--out", run], capsys)  # resuming into it: the same line
    one_line(rc, err, "metadata.json: ", why)


def test_metadata_without_invocations_still_resumes(tmp_path, finished):
    run = copy_run(finished, tmp_path)
    meta = json.loads((run / "metadata.json").read_text())
    del meta["invocations"]
    (run / "metadata.json").write_text(json.dumps(meta))
    exp = Path(meta["experiment_defs"]["tiny"]["source"])
    s = runner.run([str(exp)], run, backends="numba", stream=io.StringIO())
    assert s["kept"] == 2 and s["ran"] == 0


@pytest.mark.parametrize("content", [b"", b"\x00\x01\x02\xff\xfe" * 50, b"experiment,backend\n"])
def test_compare_runs_on_an_empty_or_binary_samples_csv(tmp_path, capsys, finished, content):
    a = copy_run(finished, tmp_path, "a")
    b = copy_run(finished, tmp_path, "b")
    shutil.rmtree(b / "cells")  # only its samples.csv speaks for it
    (b / "samples.csv").write_bytes(content)
    rc, _, err = cli(["compare-runs", a, b], capsys)
    one_line(rc, err, "samples.csv")


def test_compare_runs_rebuilds_a_truncated_samples_csv_from_the_cells(tmp_path, capsys, finished):
    a = copy_run(finished, tmp_path, "a")
    b = copy_run(finished, tmp_path, "b")
    text = (b / "samples.csv").read_text().splitlines()
    (b / "samples.csv").write_text("\n".join(text[:2]) + "\n")  # one frame of one cell left
    rc, out, err = cli(["compare-runs", a, b, "--json"], capsys)
    assert "Traceback" not in err
    rows = json.loads(out)["cells"]
    assert len(rows) == 2 and all(r["n_b"] == 3 for r in rows), rows


def test_compare_runs_threshold_nan_is_refused(tmp_path, capsys, finished):
    rc, _, err = cli(["compare-runs", finished, finished, "--threshold", "nan"], capsys)
    one_line(rc, err, "threshold")


def test_empty_csv_in_a_run_folder_reports(tmp_path, capsys, finished):
    run = copy_run(finished, tmp_path)
    (run / "extra.csv").write_bytes(b"")
    (run / "profile").mkdir()
    (run / "profile" / "p.csv").write_bytes(b"")
    rc, _, err = cli(["report", run, "--out-dir", tmp_path / "rep", "--html"], capsys)
    assert rc == 0 and "Traceback" not in err, err


@pytest.mark.parametrize("what", ["not-utf8", "folder"])
def test_unreadable_experiment_file_is_one_line(tmp_path, capsys, what):
    p = tmp_path / "bad.toml"
    if what == "folder":
        p.mkdir()
    else:
        p.write_bytes(TINY.encode() + b"# caf\xe9\n")
    rc, _, err = cli(["run", p, "--backends", "numba", "--out", tmp_path / "r"], capsys)
    one_line(rc, err, str(p), "is a folder, not an experiment file" if what == "folder" else "not UTF-8 text (byte 0xe9 on line 8)")


def test_experiment_file_with_a_bom_is_read(tmp_path):
    from rtbench import experiments

    p = tmp_path / "bom.toml"
    p.write_bytes("\ufeff".encode() + TINY.encode())
    assert experiments.load(str(p))["scenes"] == ["sphere", "plane:8"]


def test_backends_json_into_a_closed_pipe(tmp_path):
    """`rtbench backends --json | head -c1`: the reader goes away; no BrokenPipeError traceback."""
    p = subprocess.Popen([sys.executable, "-m", "rtbench.cli", "backends", "--json"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    p.stdout.close()  # the reader is gone before rtbench writes
    err = p.stderr.read().decode()
    p.wait(timeout=120)
    assert "Traceback" not in err and "BrokenPipe" not in err, err


# ---------------------------------------------------------------- 13: host memory

def test_a_plane_too_big_for_host_memory_is_refused_before_allocating(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(memory, "host_available", lambda: 1 << 30)  # 1 GiB
    rc, _, err = cli(["render", "--scene", "plane:8000000", "--width", 8, "--height", 8, "--out", tmp_path / "x.png"], capsys)
    one_line(rc, err, "plane:8000000", "GiB of host memory", "1.0 GiB are available")
    assert not (tmp_path / "x.png").exists()
    # the planes the thesis uses fit, and so does everything the suite builds
    rc, _, err = cli(["render", "--scene", "plane:2048", "--width", 8, "--height", 8, "--frames", 1,
                      "--out", tmp_path / "x.png"], capsys)
    assert rc == 0, err


def test_a_bvh_too_big_for_host_memory_is_refused(tmp_path, monkeypatch):
    from rtbench.core import bvh, scenes

    s = scenes.sphere()
    monkeypatch.setattr(memory, "host_available", lambda: 1000)
    with pytest.raises(RtbenchError, match=r"sphere: a BVH of 720 triangles: needs about .* bytes a triangle"):
        bvh.build(s)


def test_an_obj_too_big_to_read_is_refused_before_reading(tmp_path, monkeypatch):
    from rtbench.core.scenes.formats.obj import load_obj

    p = tmp_path / "m.obj"
    p.write_text(TRI * 1000)
    monkeypatch.setattr(memory, "host_available", lambda: 10_000)
    with pytest.raises(RtbenchError, match=r"m\.obj: needs about .* GiB of host memory to read"):
        load_obj(p)


def test_render_frames_keeps_only_the_last_image(tmp_path, capsys, monkeypatch):
    """`render --frames 1700` at 1920x1080 once kept every frame's image (24 GB): only the
    timings of all frames and the last frame's image are needed."""
    from rtbench import tracers

    real_get = tracers.get
    refs = []
    peak = {"n": 0}

    def counting_get(name):
        b = real_get(name)
        real_render = b.render

        def render(*a, **k):
            fr = real_render(*a, **k)
            refs.append(weakref.ref(fr))
            peak["n"] = max(peak["n"], sum(r() is not None for r in refs))
            return fr

        b.render = render
        return b

    monkeypatch.setattr(tracers, "get", counting_get)
    rc, out, err = cli(["render", "--scene", "sphere", "--width", 16, "--height", 12, "--frames", 20,
                        "--out", tmp_path / "x.png"], capsys)
    assert rc == 0, err
    assert "median of 20" in out
    assert peak["n"] <= 2, f"{peak['n']} frames alive at once"


# ---------------------------------------------------------------- 14: smaller ones

def test_render_file_mode_follows_the_umask(tmp_path, capsys):
    old = os.umask(0o022)
    try:
        rc, _, err = cli(["render", "--scene", "sphere", "--width", 8, "--height", 8, "--frames", 1,
                          "--out", tmp_path / "x.png"], capsys)
    finally:
        os.umask(old)
    assert rc == 0, err
    assert stat.S_IMODE((tmp_path / "x.png").stat().st_mode) == 0o644


@pytest.mark.parametrize("name,magic", [("x.png", b"\x89PNG"), ("x.jpg", b"\xff\xd8"), ("x.jpeg", b"\xff\xd8"),
                                        ("x.bmp", b"BM")])
def test_render_writes_the_format_its_suffix_names(tmp_path, capsys, name, magic):
    rc, _, err = cli(["render", "--scene", "sphere", "--width", 8, "--height", 8, "--frames", 1, "--out", tmp_path / name], capsys)
    assert rc == 0, err
    assert (tmp_path / name).read_bytes().startswith(magic)


def test_render_unknown_image_suffix_is_refused_before_rendering(tmp_path, capsys):
    rc, _, err = cli(["render", "--scene", "sphere", "--out", tmp_path / "x.xyz"], capsys)
    one_line(rc, err, "'.xyz'", ".png")
    assert not list(tmp_path.iterdir())


def test_backends_empty_or_repeated(tmp_path, capsys):
    exp = tmp_path / "tiny.toml"
    exp.write_text(TINY)
    rc, _, err = cli(["run", exp, "--backends", "", "--out", tmp_path / "r"], capsys)
    one_line(rc, err, "no backend named in --backends")
    rc, _, err = cli(["run", exp, "--backends", " , ", "--out", tmp_path / "r"], capsys)
    one_line(rc, err, "no backend named in --backends")
    rc, out, err = cli(["run", exp, "--backends", "numba,numba", "--dry-run"], capsys)
    one_line(rc, err, "--backends", "'numba' is named twice")


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs here")
def test_fifo_as_scene_is_one_line_and_does_not_block(tmp_path, capsys):
    fifo = tmp_path / "pipe.obj"
    os.mkfifo(fifo)
    rc, _, err = cli(["render", "--scene", fifo, "--width", 8, "--height", 8, "--out", tmp_path / "x.png"], capsys)
    one_line(rc, err, str(fifo), "is a FIFO (named pipe), not a regular file")


def test_empty_models_glob_says_so(tmp_path, capsys, monkeypatch):
    empty = tmp_path / "models"
    empty.mkdir()
    monkeypatch.setenv("RTBENCH_MODELS", str(empty))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    exp = tmp_path / "m.toml"
    exp.write_text('kind = "fps"\nscenes = ["models:*"]\nresolutions = ["16x12"]\n')
    rc, _, err = cli(["run", exp, "--backends", "numba", "--models", empty, "--out", tmp_path / "r"], capsys)
    msg = one_line(rc, err, "nothing to measure", "models:*", "no model found")
    assert "fetch-models" in msg
    assert not (tmp_path / "r").exists()


def test_width_not_a_number_names_it(tmp_path, capsys):
    rc, _, err = cli(["render", "--scene", "sphere", "--width", "abc", "--out", tmp_path / "x.png"], capsys)
    msg = one_line(rc, err, "width must be a whole number, got 'abc'")
    assert "abcx" not in msg


# ---------------------------------------------------------------- issue 30: cell files failing the schema

def _damage(path, how):
    """Overwrite one sample (or the record) of the cell file ``path`` as ``how`` says."""
    rec = json.loads(path.read_text())
    s = rec["tables"]["samples"][0]
    if how == "list":
        path.write_text("[1, 2, 3]")
        return
    if how.startswith("cell."):
        k, v = how[5:].split("=")
        rec["cell"][k] = json.loads(v)
    elif how.startswith("state"):
        rec["state"] = {"start": {"gpu": {"throttle_reasons": 5}}} if how == "state-reasons" else "hot"
    else:
        k, v = how.split("=")
        s[k] = json.loads(v)
    path.write_text(json.dumps(rec, allow_nan=True))


DAMAGES = ['frame_ms="fast"', "frame_ms=-1e308", "frame_ms=NaN", "frame_ms=Infinity", "frame_ms=0", "frame_ms=null",
           "build_ms=-3", "rays=-5", "rays=2.5", "hits=true", 'tris_tested="9"', "fps=-1", 'scene=7',
           "cell.width=0", 'cell.round=-1', 'cell.backend=""', "state", "state-reasons", "list"]


@pytest.mark.parametrize("how", DAMAGES)
def test_a_cell_failing_its_schema_is_left_out_with_one_warning_and_measured_again(tmp_path, capsys, finished, how):
    """A wrong-typed value once crashed report and every resume (frame_ms "fast": pandas'
    TypeError; a cell that is [1,2,3]: AttributeError); an impossible one (-1e308, NaN) entered
    summary.csv as its minimum, or vanished silently. Every loader leaves such a cell out with one
    warning line; a resume sets it aside and measures it again."""
    from rtbench import api

    run = copy_run(finished, tmp_path)
    victim = sorted((run / "cells").glob("*.json"))[0]
    _damage(victim, how)
    capsys.readouterr()
    data = api.load_run(run)
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and victim.name in err and "left out" in err and "again" in err, err
    assert len(data.summary) == 1 and (data.samples.frame_ms > 0).all() and data.samples.frame_ms.max() < 1e6
    results._warned.clear()  # once per run folder and process: each command below is a process of its own
    rc, out, err = cli(["export", run, "--format", "csv"], capsys)
    assert rc == 0 and "Traceback" not in err and err.count("warning") == 1, err
    results._warned.clear()
    rc, out, err = cli(["compare-runs", finished, run], capsys)
    assert rc in (0, 1, 3) and "Traceback" not in err and err.count("warning") == 1, err
    # resume: set aside under a name saying why, reported once, measured again
    log = io.StringIO()
    s = runner.run([str(finished.parent / "tiny.toml")], run, backends="numba", stream=log,
                   argv=["rtbench", "run", str(finished.parent / "tiny.toml")])
    assert s["kept"] == 1 and s["ran"] == 1, log.getvalue()
    suffix = ".corrupt" if how == "list" else ".invalid"
    assert victim.with_name(victim.name + suffix).is_file() and victim.is_file()
    assert log.getvalue().count(victim.name) == 1, log.getvalue()
    assert results.read_cells(run)[1] == []


@pytest.mark.parametrize("how", ['frame_ms="fast"', "frame_ms=-1e308", "list"])
def test_report_leaves_out_an_invalid_cell_in_one_line(tmp_path, capsys, finished, how):
    import pandas as pd

    run = copy_run(finished, tmp_path)
    victim = sorted((run / "cells").glob("*.json"))[0]
    _damage(victim, how)
    rc, _, err = cli(["report", run, "--out-dir", tmp_path / "rep", "--html"], capsys)
    assert rc == 0 and "Traceback" not in err, err
    lines = [x for x in err.splitlines() if x.strip()]
    assert len(lines) == 1 and victim.name in lines[0] and "warning" in lines[0], err
    summary = pd.read_csv(run / "summary.csv")
    assert len(summary) == 1 and summary.frame_ms_min.min() > 0 and summary.spread_pct.map(math.isfinite).all()


def test_an_impossible_measurement_fails_its_cell_and_is_never_written(tmp_path, monkeypatch):
    """A backend reporting a negative frame time: the cell fails (one line) rather than keep it."""
    from rtbench.kinds import thesis

    real = thesis.sample_row

    def negative(*a, **kw):
        row = real(*a, **kw)
        row["frame_ms"] = -1.0
        return row

    monkeypatch.setattr(thesis, "sample_row", negative)
    exp = tmp_path / "tiny.toml"
    exp.write_text(TINY)
    s = runner.run([str(exp)], tmp_path / "run", backends="numba", stream=io.StringIO())
    assert len(s["failures"]) == 2 and not list((tmp_path / "run" / "cells").glob("*.json"))
    assert all("not valid" in f["error"] and "frame_ms" in f["error"] for f in s["failures"]), s["failures"]


# ---------------------------------------------------------------- issue 30.9: no finished cell

def test_report_and_compare_runs_refuse_a_run_with_no_finished_cell_alike(tmp_path, capsys, finished):
    run = copy_run(finished, tmp_path)
    for f in (run / "cells").glob("*.json"):
        f.unlink()
    rc_r, _, err_r = cli(["report", run, "--out-dir", tmp_path / "rep"], capsys)
    rc_c, _, err_c = cli(["compare-runs", finished, run], capsys)
    line = one_line(rc_r, err_r, "no finished cell")
    assert rc_r == rc_c == 2 and one_line(rc_c, err_c, "no finished cell") == line
    assert not (tmp_path / "rep").exists() or not list((tmp_path / "rep").iterdir())


# ---------------------------------------------------------------- issue 30.4: every count has a bound

COUNT_ARGS = [  # (argv before the value, option, a value past its bound)
    (["render", "--scene", "sphere", "--width", "8", "--height", "8"], "--frames", "1000000000"),
    (["render", "--scene", "sphere", "--width", "8", "--height", "8"], "--refine", "100000"),
    (["render", "--scene", "sphere", "--width", "8", "--height", "8"], "--bands-per-gpu", "100000"),
    (["render", "--scene", "sphere", "--width", "8", "--height", "8"], "--bands-per-gpu", "-1"),
    (["render", "--scene", "sphere", "--width", "8", "--height", "8"], "--spp", "100000"),
    (["render", "--scene", "sphere", "--width", "8", "--height", "8"], "--depth", "17"),
    (["render", "--scene", "sphere", "--width", "8", "--height", "8"], "--seed", str(2**32)),
    (["run", "a1-planes", "--dry-run"], "--repeats", "1000000000"),
    (["run", "a1-planes", "--dry-run"], "--rounds", "1000000"),
    (["run", "a1-planes", "--dry-run"], "--workers", "100000"),
    (["profile", "--scene", "sphere"], "--frames", "1000000"),
    (["profile", "--scene", "sphere"], "--warmup", "1000000"),
    (["profile", "--scene", "sphere"], "--launch-skip", "-1"),
    (["profile", "--scene", "sphere"], "--launch-count", "1000000"),
    (["profile", "--scene", "sphere"], "--timeout", "100000000"),
    (["view", "--scene", "sphere", "--no-browser"], "--port", "70000"),
]


@pytest.mark.parametrize("argv, opt, value", COUNT_ARGS, ids=[f"{a[0]}{o}={v}" for a, o, v in COUNT_ARGS])
def test_every_count_has_a_bound_and_a_one_line_error(tmp_path, capsys, argv, opt, value):
    rc, _, err = cli([*argv, opt, value, *(["--out", tmp_path / "x.png"] if argv[0] == "render" else [])], capsys)
    assert rc == 2 and "Traceback" not in err, err
    errors = [x for x in err.splitlines() if "error" in x]
    assert len(errors) == 1 and opt in errors[0] and ".." in errors[0], err
    assert not (tmp_path / "x.png").exists()


def test_the_bounds_are_one_table_and_library_calls_meet_them_too():
    from rtbench.core import effects, limits

    assert effects.MAX_SPP == limits.COUNTS["spp"][1] and effects.MAX_DEPTH == limits.COUNTS["depth"][1]
    for name, (lo, hi) in limits.COUNTS.items():
        assert limits.check(name, lo) == lo and limits.check(name, hi) == hi and limits.check(name, str(hi)) == hi
        for bad in (lo - 1, hi + 1, "x", 1.5, True, None, float("nan")):
            with pytest.raises(RtbenchError, match=f"{name} must be a whole number in {lo}..{hi}"):
                limits.check(name, bad)
    with pytest.raises(RtbenchError, match="repeats must be a whole number in 1..10000"):
        runner.prepare_run(["a1-planes"], "numba", repeats=10**9)
    with pytest.raises(RtbenchError, match="rounds must be a whole number"):
        runner.prepare_run(["a1-planes"], "numba", rounds=10**9)


@pytest.mark.parametrize("key, value", [("repeats", "1000000000"), ("warmup", "1000000"), ("repeats", "0"),
                                        ("warmup", "-1"), ("repeats", "2.0")])
def test_experiment_file_counts_have_the_same_bounds(tmp_path, capsys, key, value):
    exp = tmp_path / "e.toml"
    exp.write_text(TINY.replace(f"{key} = ", f"{key} = {value}\n# ") )
    rc, _, err = cli(["run", exp, "--dry-run"], capsys)
    lo, hi = __import__("rtbench.core.limits", fromlist=["COUNTS"]).COUNTS[key]
    one_line(rc, err, f"'{key}' must be a whole number in {lo}..{hi}")


# ---------------------------------------------------------------- issue 30: comma lists

@pytest.mark.parametrize("argv, opt", [
    (["render", "--scene", "sphere", "--width", "8", "--height", "8"], "--effects"),
    (["compare", "--scene", "sphere", "--width", "8", "--height", "8"], "--effects"),
    (["run", "a1-planes", "--dry-run"], "--backends"),
    (["profile", "--scene", "sphere", "--heatmap-only"], "--backend"),
])
@pytest.mark.parametrize("value, words", [("ao,ao,,shadows", "empty item"), ("ao,,shadows", "empty item"),
                                          ("ao,", "empty item"), ("numba,numba", "named twice"),
                                          ("ao, ao", "named twice")])
def test_a_comma_list_with_an_empty_or_repeated_item_is_an_error(tmp_path, capsys, argv, opt, value, words):
    extra = ["--out", tmp_path / "x.png"] if argv[0] in ("render", "profile") else []
    rc, _, err = cli([*argv, opt, value, *extra], capsys)
    one_line(rc, err, opt, words)
    assert not (tmp_path / "x.png").exists()


def test_an_experiment_list_with_an_item_twice_is_an_error(tmp_path, capsys):
    exp = tmp_path / "e.toml"
    exp.write_text(TINY.replace('scenes = ["sphere", "plane:8"]', 'scenes = ["sphere", "plane:8", "sphere"]'))
    rc, _, err = cli(["run", exp, "--dry-run"], capsys)
    one_line(rc, err, "'scenes'", "'sphere' is listed twice")


def test_every_committed_run_meets_the_schema():
    """The schema refuses only what no measurement makes: every cell of the committed runs passes."""
    root = Path(__file__).resolve().parents[1] / "results"
    runs = [d for d in sorted(root.glob("*/")) if results.has_cells(d)]
    assert runs
    for d in runs:
        good, bad = results.read_cells(d, warn=False)
        assert good and not bad, (d.name, bad[:1])
