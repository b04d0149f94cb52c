"""Fuzzing the OBJ loader: whatever the bytes, the outcome is a valid Scene or a one-line
RtbenchError naming the file, never another exception and never a hang."""

import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rtbench.core.errors import RtbenchError
from rtbench.core.scenes.formats.obj import load_obj

FUZZ = settings(max_examples=150, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
_DIR = Path(tempfile.mkdtemp(prefix="rtbench-fuzz-"))
SMALL = b"v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 3 4\nf 1 2 5\nf 2 3 5 4\n"


def check(data: bytes, suffix: str = "obj", load=load_obj):
    """The oracle (also of tests/test_fuzz_meshfiles.py, with another suffix and loader)."""
    p = _DIR / f"fuzz.{suffix}"
    p.write_bytes(data)
    t0 = time.perf_counter()
    try:
        s = load(p)
    except RtbenchError as e:
        msg = str(e)
        assert msg.startswith(str(p) + ": "), msg
        assert "\n" not in msg and len(msg) < 400
        outcome = "error"
    else:
        # what the loader accepts is a mesh every backend can take
        assert s.vertices.dtype == np.float32 and s.faces.dtype == np.int32
        assert s.faces.ndim == 2 and s.faces.shape[1] == 3 and len(s.faces) > 0
        assert np.isfinite(s.vertices).all()
        assert s.faces.min() >= 0 and s.faces.max() < len(s.vertices)
        outcome = "scene"
    assert time.perf_counter() - t0 < 10, "the loader must not hang"
    return outcome


number = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-(10**25), 10**25).map(str),
    st.sampled_from(["nan", "inf", "-inf", "1e39", "-1e400", "0x10", "1,5", "", "--1", "1e", ".", "NaN"]),
)
index = st.one_of(
    st.integers(-12, 12).map(str),
    st.integers(-(10**30), 10**30).map(str),
    st.tuples(st.integers(-6, 6), st.integers(-3, 3)).map(lambda t: f"{t[0]}/{t[1]}"),
    st.tuples(st.integers(-6, 6), st.integers(-3, 3)).map(lambda t: f"{t[0]}//{t[1]}"),
    st.sampled_from(["1.5", "x", "", "/", "//", "1/2/3/4"]),
)
line = st.one_of(
    st.lists(number, min_size=0, max_size=7).map(lambda xs: "v " + " ".join(xs)),
    st.lists(index, min_size=0, max_size=7).map(lambda xs: "f " + " ".join(xs)),
    st.lists(number, min_size=0, max_size=3).map(lambda xs: "vn " + " ".join(xs)),
    st.lists(number, min_size=0, max_size=3).map(lambda xs: "vt " + " ".join(xs)),
    st.sampled_from(["# comment", "o obj", "g grp", "s 1", "s off", "usemtl m", "mtllib missing.mtl", "l 1 2",
                     "p 1", "", "   ", "\t", "v", "f", "vp 0.5", "curv 0 1 1 2", "cstype bspline", "\\"]),
    st.text(max_size=30),
)
obj_text = st.lists(line, max_size=40).map(lambda ls: "\n".join(ls))
ending = st.sampled_from(["\n", "\r\n", "\r"])


@FUZZ
@given(obj_text, ending)
def test_fuzz_obj_grammar(text, nl):
    check(text.replace("\n", nl).encode("utf-8", "surrogatepass") if text else b"")


@FUZZ
@given(st.binary(max_size=2000))
def test_fuzz_random_bytes(data):
    check(data)


@FUZZ
@given(st.lists(st.tuples(st.integers(0, len(SMALL) - 1), st.integers(0, 255)), min_size=1, max_size=6))
def test_fuzz_mutated_small_mesh(flips):
    check(flipped(SMALL, flips))


def flipped(data: bytes, flips) -> bytes:
    """``data`` with each (position, byte) of ``flips`` written over it (also test_fuzz_meshfiles')."""
    b = bytearray(data)
    for pos, byte in flips:
        b[pos] = byte
    return bytes(b)


@pytest.fixture(scope="module")
def cow_bytes():
    from rtbench.core.scenes.models import find_model

    try:
        return find_model("cow").read_bytes()
    except RtbenchError as e:
        pytest.skip(str(e))


def test_fuzz_truncated_cow(cow_bytes):
    @settings(max_examples=60, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
    @given(st.integers(0, len(cow_bytes)))
    def run(n):
        check(cow_bytes[:n])

    run()
    # cut inside a line: always a scene (a prefix is a smaller valid mesh) or an error
    outcomes = {check(cow_bytes[:n]) for n in (0, 1, 10, 1000, len(cow_bytes) // 2, len(cow_bytes) - 3)}
    assert outcomes <= {"scene", "error"}
    assert check(cow_bytes) == "scene"


def test_big_index_and_many_vertices_quick():
    rng = np.random.default_rng(0)
    v = "".join(f"v {a:.4f} {b:.4f} {c:.4f}\n" for a, b, c in rng.uniform(-1, 1, (50_000, 3)))
    assert check((v + "f 1 2 50001\n").encode()) == "error"
    assert check((v + "f 1 2 -50001\n").encode()) == "error"
    assert check((v + "f 1 2 50000\n").encode()) == "scene"


def test_atheris_coverage_guided_bout(tmp_path):
    """A short bout of tests/fuzz_obj_atheris.py (coverage-guided, the same oracle as above, under
    libFuzzer's 2 GB memory limit): no crash, no hang, no out-of-memory input. Run it for longer
    by hand: python tests/fuzz_obj_atheris.py -atheris_runs=1000000."""
    import subprocess
    import sys

    pytest.importorskip("atheris", reason="atheris is not installed (pip install atheris; Linux x86-64 wheels)")
    script = Path(__file__).with_name("fuzz_obj_atheris.py")
    # a fixed seed: the same bout every run (a finding reproduces); -timeout as check()'s own limit
    r = subprocess.run([sys.executable, str(script), "-atheris_runs=20000", "-seed=20181", "-max_len=4096",
                        "-timeout=20", "-rss_limit_mb=2048", f"-artifact_prefix={tmp_path}/"],
                       capture_output=True, text=True, timeout=600)
    found = {p.name: p.read_bytes()[:300] for p in tmp_path.iterdir()}
    tail = "\n".join(ln for ln in r.stderr.splitlines() if "Instrumenting" not in ln)[-3000:]
    assert r.returncode == 0 and not found, (r.returncode, found, tail)
