"""The effects on the GPU backends (tracers/cuda/effects.py, effects.cu): the device RNG equal to
rtbench.core.rng, device traces equal to the host ones, every ray type and the image against
Embree. Each test skips with the reason where its backend can't run (no GPU, no cupy)."""

from __future__ import annotations

import numpy as np
import pytest

from rtbench import tracers
from rtbench.core import effects, rng
from rtbench.core.camera import frame
from rtbench.core.compare import compare_effects
from rtbench.core.shading import psnr

from conftest import need_model

GPU_BACKENDS = [n for n in tracers.names() if tracers.declared(n, "kind") == "gpu"]
CASES = [("ao", None), ("soft-shadows", None), ("diffuse,shadows", None), ("reflection,refraction,shadows", "glass,mirror"),
         ("reflection,refraction,soft-shadows,ao,diffuse", None)]


def _live(name):
    why = tracers.availability(name)
    if why is not None:
        pytest.skip(f"{name}: {why}")
    return tracers.get(name)


@pytest.mark.gpu
def test_device_rng_equals_numpy():
    b = _live("cuda")
    import cupy

    from rtbench.tracers.cuda.effects import DeviceOps

    s = need_model("cow+floor")
    ops = DeviceOps(b, b.prepare(s))
    g = np.random.default_rng(5)
    pix = g.integers(0, 2**31, 100000).astype(np.int32)
    smp = g.integers(0, 2**32, 100000, dtype=np.uint64).astype(np.uint32)
    for bounce, seed, dim in ((0, 0, 0), (3, 12345, 2), (7, 0xFFFFFFFF, 4)):
        u1, u2 = ops.rand(cupy.asarray(pix), cupy.asarray(smp), bounce, seed, dim)
        assert np.array_equal(u1.get(), rng.rand(pix, smp, bounce, seed, dim))
        assert np.array_equal(u2.get(), rng.rand(pix, smp, bounce, seed, dim + 1))


@pytest.mark.gpu
@pytest.mark.parametrize("name", GPU_BACKENDS)
def test_trace_device_equals_trace(name):
    b = _live(name)
    import cupy

    s = need_model("cow+floor")
    prep = b.prepare(s)
    cam = frame(s, 64, 48)
    o, d = cam.rays(64, 48)
    h = b.trace(prep, o, d)
    tm = cupy.full(len(o), np.inf, np.float32)
    t, tri, ms = b.trace_device(prep, cupy.asarray(o), cupy.asarray(d), tm, False)
    assert np.array_equal(tri.get(), h.tri) and np.allclose(t.get(), h.t, rtol=1e-6) and ms >= 0
    _, occ, _ = b.trace_device(prep, cupy.asarray(o), cupy.asarray(d), cupy.full(len(o), 1e30, np.float32), True)
    assert np.array_equal(occ.get() >= 0, h.tri >= 0)


@pytest.mark.gpu
@pytest.mark.parametrize("name", GPU_BACKENDS)
@pytest.mark.parametrize("spec", ["cow+floor", "stanford-bunny+floor"])
@pytest.mark.parametrize("eff,mat", CASES)
def test_every_ray_type_against_embree(name, spec, eff, mat, reference):
    b = _live(name)
    s = need_model(spec)
    res = compare_effects(b, reference, s, 160, 120, effects.settings(eff, spp=2, material=mat))
    assert res["passed"], res["failures"]


@pytest.mark.gpu
@pytest.mark.parametrize("name", GPU_BACKENDS)
def test_device_frame_equals_host_pipeline(name):
    b = _live(name)
    s = need_model("cow+floor")
    prep = b.prepare(s)
    cam = frame(s, 96, 72)
    st = effects.settings("reflection,refraction,soft-shadows,ao,diffuse", spp=2)
    dev = b.render_effects(prep, cam, 96, 72, st)
    host = effects.render_host(b, prep, cam, 96, 72, st)
    assert psnr(dev["result"].image, host.image) >= 50 and dev["frame_ms"] > 0
    assert dev["result"].rays["primary"] == 96 * 72
    timed = b.render_effects(prep, cam, 96, 72, st, timed_=True)["result"]
    assert all(timed.trace_ms[k] > 0 for k, v in timed.rays.items() if v)
