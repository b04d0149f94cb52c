"""The warp backend's kernels on Warp's CPU device (its LLVM build of the same kernels), so a
change to tracers/warp.py is checked without a GPU where warp-lang is installed whole (the device
machine's packed wheel drops the CPU compiler, warp-clang.so; CI installs no warp): against
Embree, its live-view frame against its render(), a split frame against the full one."""

from pathlib import Path

import numpy as np
import pytest

from conftest import need_model
from rtbench import tracers
from rtbench.core.camera import frame
from rtbench.core.compare import compare
from rtbench.core.scenes import plane
from rtbench.view.encode import to_host

wp = pytest.importorskip("warp", reason="warp-lang is not installed")
if not (Path(wp.__file__).parent / "bin" / "warp-clang.so").exists():
    pytest.skip("this warp-lang has no CPU compiler (warp/bin/warp-clang.so)", allow_module_level=True)


@pytest.fixture(scope="module")
def warp_cpu():
    from rtbench.tracers.warp import WarpBackend

    return WarpBackend(device="cpu")


@pytest.mark.parametrize("spec", ["cow", "plane:32"])
def test_warp_cpu_agrees_with_embree(warp_cpu, reference, spec):
    scene = need_model(spec) if spec == "cow" else plane(32)
    res = compare(warp_cpu, reference, scene, 160, 120, repeats=1)
    assert res["passed"], res


def test_warp_cpu_render_view_and_rows_are_render(warp_cpu):
    scene = need_model("cow")
    prep = warp_cpu.prepare(scene)
    for w, h in ((64, 48), (37, 23)):
        cam = frame(scene, w, h)
        full = warp_cpu.render(prep, cam, w, h)
        img, ms = warp_cpu.render_view(prep, cam, w, h)
        host, _ = to_host(img)
        assert ms >= 0 and np.array_equal(host, full.image)
        assert np.array_equal(warp_cpu.render(prep, cam, w, h, rows=(5, 17)).image, full.image[5:17])
        assert full.rays == w * h + full.counters["shadow_rays"]
