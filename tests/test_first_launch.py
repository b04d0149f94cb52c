"""Warp's and Dr.Jit's own compiles (inside their first launch) are told like numba's and NVRTC's:
"compiling kernels (first run only...)" while they run, left out of estimates, silent when the
kernels come from the library's disk cache; the device's context is made before, never counted
as a compile. Warp runs for real on its CPU device where warp-lang has its CPU compiler; the
rest with fake modules, so that CI (no warp, no mitsuba) checks the order of things."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import types
from pathlib import Path

import numpy as np
import pytest

from rtbench.core import compiling

SRC = Path(__file__).resolve().parents[1] / "src"
LINE = "compiling kernels (first run only"


def test_a_named_section_has_its_own_figure_and_its_own_line(fresh, capsys):
    """Warp's build after numba's is told too, with Warp's figure; each kept under its own name."""
    compiling.watch("render")
    with compiling.section():  # numba's
        pass
    with compiling.section(what="warp"):
        pass
    with compiling.section(what="warp"):
        pass
    err = capsys.readouterr().err
    assert err.count(LINE) == 2, err
    assert f"{LINE}, about 15 s)" in err and f"{LINE}) ..." in err  # no figure for warp yet: no guess
    compiling._state.update(total=9.0, own={"warp": 6.0})
    compiling._record()
    rec = json.loads((fresh / "cache" / "rtbench" / "compile-seconds.json").read_text())
    assert rec == {"render": 3.0, "warp": 6.0}
    compiling._state.update(what="warp")
    assert compiling.message() == f"{LINE}, about 6 s)"


# -- warp


class _FakeWarp(types.SimpleNamespace):
    """The calls WarpBackend.warm_up makes, each noting whether a compile section was open."""

    def __init__(self, load_s):
        super().__init__(calls=[], load_s=load_s)

    def empty(self, *a, **k):
        time.sleep(0.3)  # the context: slow, and no compile
        self.calls.append(("context", compiling.compiling()))

    def synchronize_device(self, *a):
        self.calls.append(("sync", compiling.compiling()))

    def load_module(self, module, device=None):
        time.sleep(self.load_s)
        self.calls.append(("load", compiling.compiling()))


def _fake_warp_backend(monkeypatch, fake):
    import rtbench.tracers.warp as tw
    from rtbench.tracers.base import Backend

    monkeypatch.setattr(tw, "wp", fake)
    monkeypatch.setattr(tw, "_kernels", lambda: (types.SimpleNamespace(module="the module"),) * 3)
    monkeypatch.setattr(Backend, "warm_up", lambda self: fake.calls.append(("frame", compiling.compiling())))
    b = object.__new__(tw.WarpBackend)
    b.device, b.gpu = "cuda:0", True
    return b


def test_warp_s_module_build_is_a_compile_and_its_context_is_not(fresh, monkeypatch, capsys):
    compiling.watch("render")
    fake = _FakeWarp(load_s=1.3)  # a build: past the 1 s a cached load never takes
    _fake_warp_backend(monkeypatch, fake).warm_up()
    assert fake.calls == [("context", False), ("sync", False), ("load", True), ("frame", False)]
    assert 1.3 <= compiling.seconds() < 1.5  # the 0.3 s context is no compile (the ETA keeps it)
    assert capsys.readouterr().err.count(LINE) == 1
    assert compiling._state["own"].keys() == {"warp"}


def test_warp_s_module_from_its_cache_says_nothing(fresh, monkeypatch, capsys):
    compiling.watch("render")
    _fake_warp_backend(monkeypatch, _FakeWarp(load_s=0.01)).warm_up()
    assert LINE not in capsys.readouterr().err


WARP_RUN = """
import time
from rtbench.core import compiling
compiling.watch("render")
from rtbench.tracers.warp import WarpBackend
t0 = time.perf_counter()
WarpBackend(device="cpu")
print(round(compiling.seconds(), 3), round(time.perf_counter() - t0, 3))
"""


def test_warp_cpu_build_is_told_once_then_comes_from_its_cache(tmp_path):
    """Warp for real (its CPU device: the same module build through LLVM): a fresh kernel cache
    builds and says so, the next process loads it from the cache and says nothing."""
    wp = pytest.importorskip("warp", reason="warp-lang is not installed")
    if not (Path(wp.__file__).parent / "bin" / "warp-clang.so").exists():
        pytest.skip("this warp-lang has no CPU compiler (warp/bin/warp-clang.so)")
    env = dict(os.environ, PYTHONPATH=str(SRC), WARP_CACHE_PATH=str(tmp_path / "warp"),
               XDG_CACHE_HOME=str(tmp_path / "cache"))
    got = []
    for _ in range(2):
        r = subprocess.run([sys.executable, "-c", WARP_RUN], env=env, capture_output=True, text=True, timeout=600,
                           check=False)
        assert r.returncode == 0, r.stderr
        got.append((r.stderr, *map(float, r.stdout.split())))
    (err1, comp1, wall1), (err2, comp2, _) = got
    assert err1.count(LINE) == 1 and comp1 > 1.0 and comp1 < wall1, got
    assert LINE not in err2 and comp2 < 0.5, got
    assert "Module rtbench.tracers.warp" not in err1 + err2  # Warp's own load lines stay quiet
    rec = json.loads((tmp_path / "cache" / "rtbench" / "compile-seconds.json").read_text())
    assert rec.get("warp cpu", 0) > 1.0 and "render" not in rec  # Warp's figure, not numba's


# -- optix (Mitsuba / Dr.Jit)


def _fake_mitsuba(monkeypatch, first_s):
    """Fake mi/dr: the context (a copy to the device) takes 0.3 s; the first launches take
    ``first_s`` (Dr.Jit compiling; milliseconds from ~/.drjit)."""
    import rtbench.tracers.optix as to

    calls = []

    def context_copy(x):
        time.sleep(0.3)
        calls.append(("context", compiling.compiling()))

    mi = types.SimpleNamespace(Float=lambda a: a)
    dr = types.SimpleNamespace(eval=context_copy, sync_thread=lambda: None)
    monkeypatch.setattr(to, "mi", mi)
    monkeypatch.setattr(to, "dr", dr)

    def launch(name, sleep):
        def f(self, *a, **k):
            time.sleep(sleep)
            calls.append((name, compiling.compiling()))
            return "prep" if name == "prepare" else None
        return f

    for name in ("prepare", "render", "occluded", "trace"):
        monkeypatch.setattr(to.OptixBackend, name, launch(name, first_s if name == "render" else 0.0))
    b = object.__new__(to.OptixBackend)
    b.variant, b.gpu = "cuda_ad_rgb", True
    return b, calls


def test_dr_jit_s_first_launches_are_a_compile_and_the_context_is_not(fresh, monkeypatch, capsys):
    compiling.watch("render")
    b, calls = _fake_mitsuba(monkeypatch, first_s=1.3)
    b.warm_up()
    assert calls == [("context", False), ("prepare", True), ("render", True), ("occluded", True), ("trace", True)]
    assert 1.3 <= compiling.seconds() < 1.5
    assert capsys.readouterr().err.count(LINE) == 1
    assert compiling._state["own"].keys() == {"optix"}


def test_dr_jit_s_kernels_from_its_cache_say_nothing(fresh, monkeypatch, capsys):
    compiling.watch("render")
    b, _ = _fake_mitsuba(monkeypatch, first_s=0.01)
    b.warm_up()
    assert LINE not in capsys.readouterr().err


def test_the_availability_check_s_first_ray_is_a_compile_too(fresh, monkeypatch, capsys):
    """unavailable() traces one ray through OptiX (its pipeline's first compile) before any backend
    is made: the same section, after the context."""
    import rtbench.tracers.optix as to

    _, calls = _fake_mitsuba(monkeypatch, first_s=0.0)
    to.dr.has_backend = lambda kind: True
    to.dr.JitBackend = types.SimpleNamespace(CUDA="cuda")
    to.mi.set_variant = lambda v: None
    to.mi.Ray3f = to.mi.Point3f = to.mi.Vector3f = lambda *a: None
    monkeypatch.setattr(to.ctypes, "CDLL", lambda name: None)

    def pipeline(v, f):
        time.sleep(1.3)
        calls.append(("pipeline", compiling.compiling()))
        hit = types.SimpleNamespace(t=types.SimpleNamespace(numpy=lambda: np.ones(1)))
        return types.SimpleNamespace(ray_intersect_preliminary=lambda ray: hit)

    monkeypatch.setattr(to, "_scene", pipeline)
    compiling.watch("render")
    assert to.unavailable.__wrapped__() is None
    assert calls == [("context", False), ("pipeline", True)]
    assert capsys.readouterr().err.count(LINE) == 1
