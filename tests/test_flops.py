"""Chapter 6's FLOP budget: the thesis's figures reproduce, our counts match the code."""

from __future__ import annotations

import ast
import inspect

import pandas as pd
import pytest

from rtbench import flops
from rtbench.tracers import numba_cpu


def test_the_thesis_brute_force_figures_reproduce():
    # The thesis: 269,840 rays hit the cow at 1920x1080 and start shadow rays.
    tests = flops.brute_force_tests(1920 * 1080, 269_840, 5804)
    assert tests == flops.THESIS_TESTS == 13_601_325_760
    assert flops.fps_bound(tests * 20, flops.THESIS_PEAK_GFLOPS) == pytest.approx(flops.THESIS_FPS_BOUND, abs=0.005)


def _arith_ops(fn) -> int:
    src = inspect.getsource(fn.py_func if hasattr(fn, "py_func") else fn)
    tree = ast.parse(src.split("\n", 1)[1] if src.startswith("@") else src)
    return sum(isinstance(n, ast.BinOp) and isinstance(n.op, (ast.Add, ast.Sub, ast.Mult, ast.Div))
               for n in ast.walk(tree))


def test_flop_counts_are_those_of_the_code():
    # Every +, -, *, / in the slab test and in Moeller-Trumbore, as rtbench.flops counts them.
    assert _arith_ops(numba_cpu._slab) == flops.SLAB_FLOPS
    assert _arith_ops(numba_cpu._mt) == flops.MT_FLOPS


def summary(backends):
    return pd.DataFrame([{"experiment": "flop-budget", "backend": b, "scene": "cow", "triangles": 5804,
                          "width": 1920, "height": 1080, "block": "", "n": 5, "frame_ms_median": ms,
                          "fps": 1e3 / ms, "rays_median": 2.4e6, "hits_median": 250_000.0,
                          "nodes_visited_median": nv, "tris_tested_median": nt} for b, ms, nv, nt in backends])


def test_budget_rows_bounds_and_fractions():
    s = summary([("numba", 250.0, 3e7, 5e6), ("embree", 300.0, None, None)])
    fb = flops.budget(s)
    cases = list(fb.case)
    assert cases[0].startswith("brute force, thesis") and fb.fps[0] == flops.THESIS_FPS_BOUND
    ours = fb[fb.case.str.startswith("brute force, our camera, 20")].iloc[0]
    assert ours.triangle_tests == 1920 * 1080 * 5804 + 250_000 * 5804
    bvh = fb[fb.case.str.startswith("BVH")].iloc[0]
    assert bvh.flops_per_frame == 3e7 * flops.SLAB_FLOPS + 5e6 * flops.MT_FLOPS
    assert bvh.fps == pytest.approx(4375e9 / bvh.flops_per_frame)
    meas = fb[fb.case == "measured: numba"].iloc[0]
    assert meas.fps == pytest.approx(4.0) and meas.fraction_of_bvh_bound == pytest.approx(4.0 / bvh.fps)
    # Embree has no counters: its fraction is of the shared BVH's bound.
    assert fb[fb.case == "measured: embree"].iloc[0].fraction_of_bvh_bound == pytest.approx(1e3 / 300 / bvh.fps)


def test_budget_against_the_gpu_in_use():
    gpu = {"gpu": "NVIDIA H100", "fp32_peak_gflops": 60000.0}
    fb = flops.budget(summary([("cuda", 2.0, 3e7, 5e6)]), gpu, gpu_backends={"cuda"})
    assert (fb.device == "NVIDIA H100 (in use)").sum() == 4  # brute force at 20 and MT_FLOPS FLOPs, BVH, measured
    m = fb[fb.case == "measured: cuda"].iloc[0]
    assert m.device == "NVIDIA H100 (in use)"
    assert m.fraction_of_bvh_bound == pytest.approx(500.0 / (60000e9 / (3e7 * flops.SLAB_FLOPS + 5e6 * flops.MT_FLOPS)))
    assert flops.budget(pd.DataFrame({"experiment": []})).empty
