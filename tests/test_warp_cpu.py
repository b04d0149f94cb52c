"""The warp backend's kernels on Warp's CPU device (its LLVM build of the same kernels), so a
change to tracers/warp.py is checked without a GPU where warp-lang is installed whole (the device
machine's packed wheel drops the CPU compiler, warp-clang.so; CI installs no warp): the suite's
per-backend checks (against Embree; the live view's frame is render()'s) on a CPU-device
instance, and a split frame against the full one."""

from pathlib import Path

import numpy as np
import pytest

import test_tracers
import test_view
from conftest import need_model
from rtbench.core.camera import frame

wp = pytest.importorskip("warp", reason="warp-lang is not installed")
if not (Path(wp.__file__).parent / "bin" / "warp-clang.so").exists():
    pytest.skip("this warp-lang has no CPU compiler (warp/bin/warp-clang.so)", allow_module_level=True)


@pytest.fixture(scope="module")
def warp_cpu():
    from rtbench.tracers.warp import WarpBackend

    return WarpBackend(device="cpu")


@pytest.mark.parametrize("spec", ["cow", "plane:32"])
def test_warp_cpu_agrees_with_embree(warp_cpu, reference, spec):
    test_tracers.test_agrees_with_embree(warp_cpu, reference, spec)


def test_warp_cpu_render_view_is_render(warp_cpu):
    test_view.test_render_view_is_renders_image(warp_cpu)


def test_warp_cpu_rows_are_the_full_frame(warp_cpu):
    scene = need_model("cow")
    prep = warp_cpu.prepare(scene)
    for w, h in ((64, 48), (37, 23)):
        cam = frame(scene, w, h)
        full = warp_cpu.render(prep, cam, w, h)
        assert np.array_equal(warp_cpu.render(prep, cam, w, h, rows=(5, 17)).image, full.image[5:17])
        assert full.rays == w * h + full.counters["shadow_rays"]
