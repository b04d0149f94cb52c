"""Progress that tells the truth: one-time kernel compiles are announced while they run and left
out of `rtbench run`'s estimate; Ctrl-C ends a command within a second, whatever it is doing."""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rtbench import runner
from rtbench.core import compiling

SRC = Path(__file__).resolve().parents[1] / "src"


class _Cell:
    def __init__(self, cost):
        self.cost, self.label = cost, "cell"


def test_the_estimate_leaves_out_compiles(fresh, monkeypatch):
    clock = [100.0]
    monkeypatch.setattr(time, "perf_counter", lambda: clock[0])
    prog = runner.Progress([_Cell(1)] * 100, io.StringIO())
    compiling._start()  # the first cell compiles for 60 s and measures for 1 s
    clock[0] += 60
    compiling._end()
    clock[0] += 1
    prog.step(_Cell(1))
    line = prog.line("next")
    assert "~1m39s left" in line and "1m00s of it compiling" in line, line  # not ~1h40m


def test_a_compile_is_announced_once_with_this_machine_s_figure(fresh, capsys):
    compiling.watch("render --refine")
    assert compiling.message() == f"compiling kernels (first run only, about {compiling.DEFAULTS['render --refine']:.0f} s)"
    with compiling.section():
        pass
    with compiling.section():
        pass
    err = capsys.readouterr().err
    assert err.count("compiling kernels (first run only") == 1
    compiling._state["total"] = 42.0
    compiling._record()
    rec = json.loads((fresh / "cache" / "rtbench" / "compile-seconds.json").read_text())
    assert rec == {"render --refine": 42.0} and compiling.estimate("render --refine") == 42.0
    compiling._state["total"] = 5.0  # a partial compile (most kernels cached) keeps the figure
    compiling._record()
    assert compiling.estimate("render --refine") == 42.0


def test_a_gpu_module_from_the_disk_cache_is_not_announced(fresh, capsys):
    """section(announce_after=): a module load that ends before the delay (cupy's disk cache) says
    nothing; one that lasts (NVRTC compiling) says it once."""
    compiling.watch("render")
    with compiling.section(announce_after=0.5):
        pass
    assert "compiling kernels" not in capsys.readouterr().err
    with compiling.section(announce_after=0.05):
        time.sleep(0.3)
    assert capsys.readouterr().err.count("compiling kernels (first run only") == 1


def test_run_s_progress_says_compiling_while_it_compiles(fresh):
    out = io.StringIO()
    prog = runner.Progress([_Cell(1)] * 3, out)
    compiling.notify = prog.compiling
    prog.show("a2-objects numba cow 64x48")
    compiling._state["label"] = "run"
    with compiling.section():
        pass
    lines = out.getvalue().splitlines()
    assert lines[-1].endswith("| a2-objects numba cow 64x48 | compiling kernels (first run only, about 40 s)")


def test_numba_compiles_are_seen(fresh, tmp_path, monkeypatch):
    """numba's compile event (a cache miss) starts the clock; a cache hit does not."""
    mod = tmp_path / "kern.py"
    mod.write_text("import numba\n@numba.njit(cache=True)\ndef f(x):\n    return x + 1\n", encoding="utf-8")
    code = ("import sys; sys.path.insert(0, sys.argv[1]); from rtbench.core import compiling; "
            "compiling.watch('x'); import kern; kern.f(1); print(compiling._state['announced'])")
    env = dict(os.environ, PYTHONPATH=str(SRC), NUMBA_CACHE_DIR=str(tmp_path / "nc"))
    for want in ("True", "False"):  # compiled, then loaded from the cache
        r = subprocess.run([sys.executable, "-c", code, str(tmp_path)], env=env, capture_output=True, text=True,
                           timeout=300)
        assert r.returncode == 0 and r.stdout.strip() == want, r.stderr
        assert ("compiling kernels" in r.stderr) == (want == "True")


STUCK = """
import sys, threading, time
from rtbench import cli
def hang():
    time.sleep(60)
with cli._prompt_interrupt(0.5):
    try:
        print("ready", flush=True)
        time.sleep(60)
    except KeyboardInterrupt:  # an orderly stop that waits on a busy thread (a compile in the view)
        t = threading.Thread(target=hang, daemon=True)
        t.start()
        t.join()
"""


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_ctrl_c_ends_a_command_within_a_second(sig):
    if sig == signal.SIGTERM:
        code = STUCK.replace("with cli.", "import signal\nsignal.signal(signal.SIGTERM, "
                                          "lambda *a: (_ for _ in ()).throw(KeyboardInterrupt))\nwith cli.")
    else:
        code = STUCK
    old = signal.getsignal(signal.SIGINT)
    if old == signal.SIG_IGN:  # a background job's ignored SIGINT is inherited: the child gets a handler
        signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        p = subprocess.Popen([sys.executable, "-c", code], env=dict(os.environ, PYTHONPATH=str(SRC)),
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    finally:
        signal.signal(signal.SIGINT, old)
    try:
        assert p.stdout.readline().strip() == "ready"
        t = time.perf_counter()
        p.send_signal(sig)
        rc = p.wait(10)
        took = time.perf_counter() - t
    finally:
        if p.poll() is None:
            p.kill()
    assert rc == 130 and took < 1.5, (rc, took, p.stderr.read())
    assert "rtbench: interrupted" in p.stderr.read()


def test_an_orderly_end_is_left_alone(capsys):
    from rtbench import cli

    with cli._prompt_interrupt(0.1):
        pass
    assert cli.main(["backends", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)
