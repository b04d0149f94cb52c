"""The command line: bad inputs give one clear line and a non-zero exit, never a traceback."""

import contextlib
import io
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rtbench import cli
from rtbench.core import compare
from rtbench.core.errors import RtbenchError

ROOT = Path(__file__).resolve().parents[1]
TRI = "v 0 0 0\nv 1 0 0\nv 0 1 0\n"

# name -> (file content, words the error must contain); None content = missing file
BAD_FILES = {
    "empty": (b"", "empty file"),
    "blank": (b"\n  \n\t\n", "empty file"),
    "nan-vertex": ((TRI + "v nan 1 0\nf 1 2 4\n").encode(), "non-finite"),
    "inf-vertex": ((TRI + "v 0 inf 0\nf 1 2 4\n").encode(), "non-finite"),
    "huge-coordinate": ((TRI + "v 0 1e39 0\nf 1 2 4\n").encode(), "float32 range"),
    "index-out-of-range": ((TRI + "f 1 2 7\n").encode(), "out of range"),
    "negative-out-of-range": ((TRI + "f -1 -2 -9\n").encode(), "out of range"),
    "huge-index": ((TRI + "f 1 2 99999999999999999999\n").encode(), "out of range"),
    "zero-index": ((TRI + "f 0 1 2\n").encode(), "out of range"),  # OBJ counts from 1
    # found by atheris (tests/fuzz_obj_atheris.py): trimesh sized its arrays by the index (> 2 GB)
    "huge-index-in-slashes": (b"v 8  0 0  3\n3333v 0 0   0 0 13333333333333\nf 1/1/1 33333331/1/-1\n",
                              "line 3: a face needs at least 3 vertices"),  # two references: too few
    "non-mesh-text": (b"Dear reader,\nthis is a letter, not a mesh.\n", "no triangles"),
    "vertices-only": (TRI.encode(), "no triangles"),
    "lines-only": ((TRI + "l 1 2\nl 2 3\n").encode(), "no triangles"),
    "non-number": ((TRI + "f 1 2 x\n").encode(), "not a number"),
    "degenerate": (b"v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n", "degenerate"),
    "garbage-bytes": (bytes(np.random.default_rng(1).integers(0, 256, 4096, dtype=np.uint8)), "not a text OBJ"),
    "nul-bytes": (b"v 0 0 0\x00\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "NUL byte"),
    "non-utf8": ((TRI + "# caf\xe9\nf 1 2 3\n").encode("latin-1"), "not UTF-8"),
    "missing": (None, "no such file"),
}
GOOD_FILES = {
    "quad": (TRI + "v 1 1 0\nf 1 2 4 3\n", 2),
    "pentagon": ("v 0 0 0\nv 1 0 0\nv 1.2 0.8 0\nv 0.5 1.3 0\nv -0.2 0.8 0\nf 1 2 3 4 5\n", 3),
    "negative-indices": (TRI + "f -3 -2 -1\n", 1),
    "slashes": (TRI + "vt 0 0\nvn 0 0 1\nf 1/1/1 2/1/1 3/1/1\n", 1),
    "bom-crlf": ("\ufeff" + (TRI + "f 1 2 3\n").replace("\n", "\r\n"), 1),
    "groups-and-missing-mtl": ("mtllib nowhere.mtl\no a\nusemtl m\n" + TRI + "f 1 2 3\no b\nf 3 2 1\n", 2),
}


def run_cli(args, capsys):
    """rtbench in-process: (exit code, stdout, stderr)."""
    try:
        rc = cli.main(args)
    except SystemExit as e:  # argparse usage errors
        rc = e.code
    out, err = capsys.readouterr()
    return rc, out, err


def assert_one_line_error(rc, err, *words):
    assert rc not in (0, None), "a bad input must exit non-zero"
    assert "Traceback" not in err
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    msg = lines[-1]
    assert "error" in msg
    for w in words:
        assert w.lower() in msg.lower(), f"{w!r} not in {msg!r}"
    return msg


def write(tmp_path, name, content):
    p = tmp_path / f"{name}.obj"
    if content is not None:
        p.write_bytes(content if isinstance(content, bytes) else content.encode())
    return p


@pytest.mark.parametrize("name", list(BAD_FILES))
def test_bad_file_one_line(tmp_path, capsys, name):
    content, why = BAD_FILES[name]
    p = write(tmp_path, name, content)
    rc, out, err = run_cli(["render", "--scene", str(p), "--width", "8", "--height", "8",
                            "--out", str(tmp_path / "x.png")], capsys)
    msg = assert_one_line_error(rc, err, str(p), why)
    assert len(err.strip().splitlines()) == 1, err
    assert rc == RtbenchError.exit_code, msg
    assert not (tmp_path / "x.png").exists(), "no image from a bad scene"
    assert not list(tmp_path.glob(".x.png*")), "no half-written file"


@pytest.mark.parametrize("name", list(GOOD_FILES))
def test_polygons_and_variants_load(tmp_path, capsys, name):
    content, n = GOOD_FILES[name]
    p = write(tmp_path, name, content)
    from rtbench.core.scenes import load_scene

    assert load_scene(str(p)).n_triangles == n
    rc, out, err = run_cli(["render", "--scene", str(p), "--width", "16", "--height", "12",
                            "--out", str(tmp_path / "x.png")], capsys)
    assert rc == 0, err
    assert (tmp_path / "x.png").stat().st_size > 0


def test_folder_as_scene(tmp_path, capsys):
    d = tmp_path / "dir.obj"
    d.mkdir()
    rc, _, err = run_cli(["render", "--scene", str(d), "--out", str(tmp_path / "x.png")], capsys)
    assert_one_line_error(rc, err, str(d), "folder")


def test_million_vertices_no_faces_is_quick(tmp_path, capsys):
    import time

    p = tmp_path / "million.obj"
    rng = np.random.default_rng(0)
    np.savetxt(p, rng.uniform(-1, 1, (1_000_000, 3)), fmt="v %.5f %.5f %.5f")
    t0 = time.perf_counter()
    rc, _, err = run_cli(["render", "--scene", str(p), "--width", "8", "--height", "8",
                          "--out", str(tmp_path / "x.png")], capsys)
    elapsed = time.perf_counter() - t0
    assert_one_line_error(rc, err, str(p), "no triangles")
    assert elapsed < 30, f"took {elapsed:.1f} s"


def test_no_traceback_in_a_real_process(tmp_path):
    """The same, end to end in a fresh interpreter: stderr is one line, exit code 2."""
    p = write(tmp_path, "bad", (TRI + "f 1 2 9\n").encode())
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    r = subprocess.run([sys.executable, "-m", "rtbench.cli", "render", "--scene", str(p), "--out",
                        str(tmp_path / "x.png")], capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr
    assert str(p) in r.stderr and "out of range" in r.stderr


# --- command-line values -------------------------------------------------------------------------

@pytest.mark.parametrize("w,h,why", [("0", "480", "positive"), ("640", "0", "positive"), ("-3", "480", "positive"),
                                     ("640", "-1", "positive"), ("abc", "480", "width must be a whole number, got 'abc'"),
                                     ("2.5", "480", "width must be a whole number, got '2.5'"), ("1000000", "1000000", "larger than"),
                                     ("16384", "16384", "memory")])
def test_bad_resolution(tmp_path, capsys, monkeypatch, w, h, why):
    from rtbench.core import camera

    monkeypatch.setattr(camera, "host_memory", lambda: 8 * 2**30)  # the same answer on any machine
    for verb in (["render", "--out", str(tmp_path / "x.png")], ["compare"]):
        rc, _, err = run_cli([*verb, "--scene", "sphere", "--width", w, "--height", h], capsys)
        assert_one_line_error(rc, err, "resolution", why)
    assert not (tmp_path / "x.png").exists()


def test_unknown_scene_lists_valid(capsys, tmp_path):
    rc, _, err = run_cli(["render", "--scene", "teacup", "--out", str(tmp_path / "x.png")], capsys)
    assert_one_line_error(rc, err, "teacup", "plane:N", "sphere", "cow", "stanford-bunny")


def test_unknown_backend_lists_valid(capsys, tmp_path):
    rc, _, err = run_cli(["render", "--scene", "sphere", "--backend", "vulkan", "--out", str(tmp_path / "x.png")],
                         capsys)
    assert_one_line_error(rc, err, "vulkan", "embree", "numba", "cuda")
    rc, _, err = run_cli(["compare", "--scene", "sphere", "--reference", "vulkan"], capsys)
    assert_one_line_error(rc, err, "vulkan", "embree")


def test_unknown_builder(capsys, tmp_path):
    rc, _, err = run_cli(["render", "--scene", "sphere", "--builder", "octree", "--out", str(tmp_path / "x.png")],
                         capsys)
    assert_one_line_error(rc, err, "octree", "binned", "thesis")


def test_missing_model_says_how(capsys, tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.delenv("RTBENCH_MODELS", raising=False)
    rc, _, err = run_cli(["render", "--scene", "cow", "--out", str(tmp_path / "x.png")], capsys)
    assert_one_line_error(rc, err, "cow", "fetch-models")


def test_out_folder_missing(capsys, tmp_path):
    rc, _, err = run_cli(["render", "--scene", "sphere", "--width", "8", "--height", "8",
                          "--out", str(tmp_path / "no" / "x.png")], capsys)
    assert_one_line_error(rc, err, "does not exist")


@pytest.mark.parametrize("value", ["0", "-2", "many"])
def test_bad_repeats(capsys, value):
    p = cli.build_parser()
    verbs = [a for a in p._subparsers._group_actions[0].choices.items()
             if any("--repeats" in act.option_strings for act in a[1]._actions)]
    if not verbs:
        pytest.skip("no verb takes --repeats yet")
    for name, sub in verbs:
        positional = [a for a in sub._actions if not a.option_strings and a.required]
        args = [name] + ["x"] * len(positional) + ["--repeats", value]
        rc, _, err = run_cli(args, capsys)
        assert rc == 2 and "Traceback" not in err
        assert "--repeats" in err and ("positive" in err or "whole number" in err)


def test_positive_int_for_library_callers():
    from rtbench.commands.core import positive_int

    assert positive_int("3") == 3
    for v in ("0", "-1", "x", None):
        with pytest.raises(RtbenchError):
            positive_int(v)


# --- working verbs -------------------------------------------------------------------------------

def test_backends(capsys):
    rc, out, _ = run_cli(["backends", "--json"], capsys)
    assert rc == 0
    rows = json.loads(out)
    by = {r["backend"]: r for r in rows}
    assert by["embree"]["available"] and "embreex" in by["embree"]
    assert by["numba"]["available"]
    for r in rows:
        assert r["available"] or r["why"]
    rc, out, _ = run_cli(["backends"], capsys)
    assert rc == 0 and "embree" in out and "numba" in out


def test_render_writes_png(capsys, tmp_path):
    from PIL import Image

    out = tmp_path / "s.png"
    rc, text, err = run_cli(["render", "--scene", "sphere", "--width", "40", "--height", "30", "--out", str(out)],
                            capsys)
    assert rc == 0, err
    im = np.asarray(Image.open(out))
    assert im.shape == (30, 40, 3)
    assert "sphere" in text and "FPS" in text and "median of 5" in text and "rays/s" in text
    rc, text, err = run_cli(["render", "--scene", "sphere", "--width", "40", "--height", "30", "--frames", "2",
                             "--out", str(out)], capsys)
    assert rc == 0 and "median of 2" in text, err


REQUIRED = ["hit_agreement", "triangle_agreement", "t_rel_err_p50", "t_rel_err_p99", "shadow_agreement",
            "image_psnr_db", "numba_rays_per_s", "embree_rays_per_s"]


def test_compare_json(capsys):
    rc, out, err = run_cli(["compare", "--backend", "numba", "--reference", "embree", "--scene", "sphere",
                            "--width", "160", "--height", "120", "--json"], capsys)
    assert rc == 0, err
    res = json.loads(out)  # exactly one JSON object on stdout
    assert isinstance(res, dict)
    for k in REQUIRED:
        assert k in res
    assert res["passed"] and res["hit_agreement"] >= compare.THRESHOLDS["hit_agreement"]
    assert res["numba_rays_per_s"] > 0 and res["embree_rays_per_s"] > 0


def test_compare_fails_on_thresholds(capsys, monkeypatch):
    monkeypatch.setitem(compare.THRESHOLDS, "hit_agreement", 1.5)  # unreachable
    rc, out, err = run_cli(["compare", "--scene", "sphere", "--width", "64", "--height", "48", "--json"], capsys)
    assert rc == 1
    res = json.loads(out)
    assert not res["passed"] and any("hit_agreement" in f for f in res["failures"])
    assert_one_line_error(rc, err, "disagrees", "hit_agreement")


def test_compare_fails_on_a_broken_backend(capsys, monkeypatch):
    """A backend that misses a tenth of its hits is caught (exit 1), JSON still printed."""
    from rtbench import tracers
    from rtbench.tracers.numba_cpu import NumbaBackend

    class Broken(NumbaBackend):
        name = "broken"

        def trace(self, prep, origins, dirs, tmax=None):
            h = super().trace(prep, origins, dirs, tmax)
            h.tri[::10] = -1
            h.t[::10] = np.inf
            return h

    monkeypatch.setitem(tracers.REGISTRY, "broken", ("rtbench.tracers.numba_cpu", "NumbaBackend"))
    monkeypatch.setitem(tracers._cache, "broken", (Broken, None))
    rc, out, err = run_cli(["compare", "--backend", "broken", "--scene", "sphere", "--width", "64",
                            "--height", "48", "--json"], capsys)
    assert rc == 1
    res = json.loads(out)
    assert res["hit_agreement"] < 0.999 and not res["passed"]
    assert_one_line_error(rc, err, "broken disagrees with embree")


def test_unknown_experiment_lists_valid(capsys, tmp_path):
    if "run" not in cli.build_parser()._subparsers._group_actions[0].choices:
        pytest.skip("no run verb yet")
    rc, _, err = run_cli(["run", "no-such-experiment", "--out", str(tmp_path / "r")], capsys)
    assert_one_line_error(rc, err, "no-such-experiment", "valid:", "a1-planes")
    assert not (tmp_path / "r").exists() or not any((tmp_path / "r").iterdir())


def test_gpu_failure_mid_run_is_one_line(capsys, monkeypatch, tmp_path):
    """A kernel launch that fails (cupy raises its driver error) ends in one line and exit 3."""
    from rtbench import tracers
    from rtbench.tracers.numba_cpu import NumbaBackend

    LaunchError = type("CUDADriverError", (RuntimeError,), {"__module__": "cupy_backends.cuda.api.driver"})

    class Faulty(NumbaBackend):
        name = "faulty"
        error_modules = ("cupy", "cupy_backends")  # declared: its errors are the device's

        def render(self, prep, camera, width, height, rows=None):
            raise LaunchError("CUDA_ERROR_LAUNCH_FAILED: unspecified launch failure\n(more)")

    monkeypatch.setitem(tracers.REGISTRY, "faulty", ("rtbench.tracers.numba_cpu", "NumbaBackend"))
    monkeypatch.setitem(tracers._cache, "faulty", (Faulty, None))
    rc, out, err = run_cli(["render", "--backend", "faulty", "--scene", "sphere", "--width", "32", "--height", "24",
                            "--out", str(tmp_path / "x.png")], capsys)
    assert rc == 3
    assert not (tmp_path / "x.png").exists()
    assert_one_line_error(rc, err, "GPU failure", "CUDA_ERROR_LAUNCH_FAILED")


def test_other_exceptions_are_not_swallowed(monkeypatch):
    """Only GPU libraries' errors become one line: a bug in rtbench still shows its traceback."""
    monkeypatch.setattr(cli, "build_parser", lambda: type("P", (), {"parse_args": lambda self, a: type(
        "A", (), {"func": staticmethod(lambda args: (_ for _ in ()).throw(ZeroDivisionError("bug")))})()})())
    with pytest.raises(ZeroDivisionError):
        cli.main([])


def test_old_gpu_is_unavailable_with_the_reason():
    from rtbench.tracers.cuda import capability_problem

    why = capability_problem(6, 1, "NVIDIA GeForce GTX 1060 6GB")
    assert "7.0" in why and "6.1" in why and "GTX 1060" in why
    assert capability_problem(9, 0) is None and capability_problem(7, 0) is None


# Command-line values from a grammar of good and bad ones: whatever the mix, `render` either
# writes its PNG and exits 0, or says one line and exits non-zero; never a traceback.
_WORDS = st.sampled_from(["0", "-1", "1", "2", "7", "64", "1e3", "abc", "", " ", "nan", "99999999999", "2.5"])
_RENDER_ARGS = st.fixed_dictionaries({}, optional={
    "--scene": st.sampled_from(["sphere", "plane:8", "plane:7", "plane:-2", "nosuch", "cow.obj", "/", "plane:"]),
    "--backend": st.sampled_from(["numba", "embree", "nosuch", "cuda", ""]),
    "--width": _WORDS, "--height": _WORDS, "--frames": _WORDS, "--refine": _WORDS,
    "--builder": st.sampled_from(["binned", "thesis", "nosuch"]),
    "--gpus": st.sampled_from(["1", "0", "all", "x"]),
})


@settings(max_examples=150, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(_RENDER_ARGS)
def test_fuzz_render_arguments(tmp_path_factory, args):
    out = tmp_path_factory.mktemp("fz") / "f.png"
    argv = ["render", "--out", str(out)]
    for k, v in args.items():
        argv += [k, v]
    if "--width" not in args:
        argv += ["--width", "16"]
    if "--height" not in args:
        argv += ["--height", "12"]
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            rc = cli.main(argv)
        except SystemExit as e:  # argparse: usage + one error line, exit 2
            rc = e.code
    text = err.getvalue()
    assert "Traceback" not in text
    if rc == 0:
        assert out.is_file()
    else:
        assert not out.exists()
        errors = [ln for ln in text.splitlines() if "error:" in ln]
        assert len(errors) == 1 and rc in (2, 3), (argv, text)


@pytest.mark.parametrize("argv, words", [
    (["render", "--scene", "cow", "--models", "/nonexistent-folder", "--out", "x.png"], "no such folder"),
    (["run", "a2-objects", "--models", "/nonexistent-folder", "--out", "r"], "no such folder"),
    (["fetch-models", "nosuch"], "unknown model 'nosuch'"),
])
def test_bad_models_arguments_are_one_line(capsys, tmp_path, monkeypatch, argv, words):
    monkeypatch.chdir(tmp_path)
    rc, _, err = run_cli(argv, capsys)
    assert_one_line_error(rc, err, words)
    assert not any(tmp_path.iterdir())  # nothing written, nothing downloaded


def test_compare_for_a_person(capsys, monkeypatch):
    rc, out, _ = run_cli(["compare", "--scene", "sphere", "--width", "64", "--height", "48"], capsys)
    assert rc == 0 and "numba against embree" in out and "hit agreement" in out and out.strip().endswith("passed")
    monkeypatch.setitem(compare.THRESHOLDS, "hit_agreement", 1.5)  # unreachable
    rc, out, err = run_cli(["compare", "--scene", "sphere", "--width", "64", "--height", "48"], capsys)
    assert rc == 1 and "FAILED" in out
    assert_one_line_error(rc, err, "disagrees", "hit_agreement")
