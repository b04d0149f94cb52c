"""Chapter 6 recomputed from our own run: what peak FP32 allows for brute force and for the BVH.

The thesis: brute force at 1920x1080 on the cow needs pixels x triangles primary tests plus
hits x triangles shadow tests (13,601,325,760 for its camera); at 20 FLOPs a test and the
GTX 1060's 4,375 GFLOP/s that bounds brute force at 16.08 FPS. We recompute the same with our
camera's hit count, against the GTX 1060 and the GPU in use, then the bound with the BVH from the
measured counters, and put the measured FPS beside it as a fraction.
"""

from __future__ import annotations

import pandas as pd

# The thesis's figures (chapter 6), for the comparison row; never used for our own rows.
THESIS_GPU = "GTX 1060 6 GB (thesis)"
THESIS_PEAK_GFLOPS = 4375.0
THESIS_FLOPS_PER_TEST = 20
THESIS_TESTS = 13_601_325_760
THESIS_FPS_BOUND = 16.08
THESIS_WIDTH, THESIS_HEIGHT, THESIS_TRIANGLES = 1920, 1080, 5804

# FLOPs counted from tracers/numba_cpu.py (every backend mirrors it). Counted: add, sub, mul, div
# (an FMA is two, as peak rates count it); min/max/compares are not counted.
#   _slab: per axis 2 sub + 2 mul for the two planes = 4, x3 axes = 12, + 1 mul widening tf = 13
#          (and 13 min/max/compare, not counted).
SLAB_FLOPS = 13
#   _mt, a test that runs to the end: q = d x e2 (6 mul + 3 sub = 9), a = e1.q (3 mul + 2 add = 5),
#   f = 1/a (1), s = o - v0 (3), the watertight edge slack g = tol*|s|_1*|f| (4) and
#   tol_u = g*|e2|_1 (3), u = f*(s.q) (6), 1 + tol_u (1), tol_v = g*|e1|_1 (3), r = s x e1 (9),
#   v = f*(d.r) (6), u+v and 1 + (tol_u + tol_v) (3), t = f*(e2.r) (6): 59. A test rejected at u
#   costs 32 (9 + 5 + 1 + 3 + 4 + 3 + 6 + 1). Plain Listing 4.2 (no slack) is 46 and 24.
MT_FLOPS = 59
MT_FLOPS_EARLY_OUT = 32


def brute_force_tests(pixels: int, hits: int, triangles: int) -> int:
    """Every primary ray against every triangle, then every hit's shadow ray against every triangle."""
    return pixels * triangles + hits * triangles


def fps_bound(flops_per_frame: float, peak_gflops: float) -> float:
    return peak_gflops * 1e9 / flops_per_frame if flops_per_frame > 0 else float("inf")


def bvh_flops(nodes_visited: float, tris_tested: float) -> float:
    """A lower bound on a frame's FLOPs with the BVH: each visited node cost at least the one slab
    test that let the ray in (siblings tested and missed are extra), each triangle tested a full
    Moeller-Trumbore test. A lower bound on the work makes the FPS bound an upper bound."""
    return nodes_visited * SLAB_FLOPS + tris_tested * MT_FLOPS


def budget(summary: pd.DataFrame, gpu: dict | None = None, gpu_backends=()) -> pd.DataFrame:
    """The FLOP budget table from a run's summary (experiment 'flop-budget'); ``gpu_backends``:
    the backends that ran on the GPU (samples.csv's kind), measured against the GPU's bound."""
    s = summary[summary.experiment == "flop-budget"] if len(summary) else summary
    if s.empty:
        return pd.DataFrame()
    devices = [(THESIS_GPU, THESIS_PEAK_GFLOPS)]
    if gpu and gpu.get("fp32_peak_gflops"):
        devices.append((f"{gpu['gpu']} (in use)", float(gpu["fp32_peak_gflops"])))
    rows = [{"case": "brute force, thesis's camera (thesis figures)", "device": THESIS_GPU,
             "peak_gflops": THESIS_PEAK_GFLOPS, "flops_per_test": THESIS_FLOPS_PER_TEST,
             "triangle_tests": THESIS_TESTS, "box_tests": 0,
             "flops_per_frame": THESIS_TESTS * THESIS_FLOPS_PER_TEST, "fps": THESIS_FPS_BOUND,
             "source": "thesis, chapter 6"}]
    first = s.iloc[0]
    w, h, tri = int(first.width), int(first.height), int(first.triangles)
    hits = s["hits_median"].dropna()
    if len(hits):
        tests = brute_force_tests(w * h, int(hits.iloc[0]), tri)
        for fpt, what in ((THESIS_FLOPS_PER_TEST, "20 FLOPs a test as the thesis"), (MT_FLOPS, f"{MT_FLOPS} FLOPs a test counted from our code")):
            for dev, peak in devices:
                rows.append({"case": f"brute force, our camera, {what}", "device": dev, "peak_gflops": peak,
                             "flops_per_test": fpt, "triangle_tests": tests, "box_tests": 0,
                             "flops_per_frame": tests * fpt, "fps": fps_bound(tests * fpt, peak),
                             "source": f"bound: {w}x{h} x {tri} + {int(hits.iloc[0])} hits x {tri}"})
    counted = s.dropna(subset=["nodes_visited_median", "tris_tested_median"])
    bounds = {}
    for r in counted.itertuples():
        f = bvh_flops(r.nodes_visited_median, r.tris_tested_median)
        for dev, peak in devices:
            b = fps_bound(f, peak)
            bounds[(r.backend, dev)] = b
            bounds.setdefault(("*", dev), b)
            rows.append({"case": f"BVH, counters measured by {r.backend}", "device": dev, "peak_gflops": peak,
                         "flops_per_test": MT_FLOPS, "triangle_tests": int(r.tris_tested_median),
                         "box_tests": int(r.nodes_visited_median), "flops_per_frame": f, "fps": b,
                         "source": f"bound: {r.nodes_visited_median / r.rays_median:.1f} nodes and "
                                   f"{r.tris_tested_median / r.rays_median:.1f} triangles a ray"})
    for r in s.itertuples():
        on_gpu = r.backend in set(gpu_backends)
        dev = devices[-1][0] if (on_gpu and len(devices) > 1) else THESIS_GPU
        b = bounds.get((r.backend, dev), bounds.get(("*", dev)))
        where = "" if on_gpu else "; a CPU backend, its fraction is of the GTX 1060's bound"
        rows.append({"case": f"measured: {r.backend}", "device": dev, "peak_gflops": None, "flops_per_test": None,
                     "triangle_tests": None, "box_tests": None, "flops_per_frame": None, "fps": r.fps,
                     "fraction_of_bvh_bound": r.fps / b if b else None,
                     "source": f"median of {int(r.n)} frames ({r.frame_ms_median:.2f} ms){where}"})
    return pd.DataFrame(rows)
