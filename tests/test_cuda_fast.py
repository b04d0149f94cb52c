"""The fast `cuda` backend: its kernel against Embree on the thesis's scenes, split frames,
counters from the counting build, the GPU LBVH as its builder, clear errors. The GPU tests skip
with the reason where cupy or a GPU is missing; the CPU-side logic (fast.cu itself, compiled with
g++ over a shim of the CUDA built-ins) is tested everywhere."""

from __future__ import annotations

import numpy as np
import pytest

from rtbench import tracers
from rtbench.core import bvh as bvhmod
from rtbench.core import compare, shading
from rtbench.core.bvh.flatten import to_node4
from rtbench.core.bvh.layout import TRI_VERTS
from rtbench.core.camera import frame
from rtbench.core.errors import RtbenchError
from rtbench.core.scenes import load_scene
from rtbench.tracers.cuda import row_range
from rtbench.tracers.cuda import fast

from conftest import need_model

WHY = tracers.availability("cuda")


def needs_gpu(f):
    """The gpu mark, and a skip that says why where the cuda backend can't run."""
    return pytest.mark.gpu(pytest.mark.skipif(WHY is not None, reason=f"cuda unavailable: {WHY}")(f))


def _scene(spec):
    return need_model(spec) if spec in ("cow", "stanford-bunny") else load_scene(spec)


def test_one_kernel_one_set_of_defaults():
    """fast.cu has one switch left, the counting twin (COUNTERS, defaulted in common.cuh and
    spelled `#if COUNTERS` everywhere); its other defaults are fast.py's."""
    import re
    from pathlib import Path

    assert fast.kernel_options() == () and fast.kernel_options(counters=True) == ("-DCOUNTERS=1",)
    here = Path(fast.__file__).parent
    for f in ("fast.cu", "refine.cu", "upload.cu", "frame.cuh", "traverse.cuh"):  # header guards aside
        switches = re.findall(r"^#if(?:n?def)? (?!RTBENCH_)(\w+)", (here / f).read_text(encoding="utf-8"), re.M)
        assert set(switches) <= {"COUNTERS", "__CUDACC_RTC__"}, (f, switches)
    assert re.findall(r"^#ifndef (\w+)", (here / "common.cuh").read_text(encoding="utf-8"), re.M)[:2] == [
        "RTBENCH_COMMON_CUH", "COUNTERS"]
    for f in sorted(here.glob("*.cu*")):  # one spelling of the switch
        assert not re.search(r"^#ifdef COUNTERS", f.read_text(encoding="utf-8"), re.M), f.name
    assert fast.FastBackend().block == fast.DEFAULT_BLOCK == (8, 16)


def test_bad_arguments_are_one_line_errors():
    with pytest.raises(RtbenchError, match="unknown BVH builder"):
        fast.FastBackend(builder="nope")
    with pytest.raises(RtbenchError, match="block"):
        fast.FastBackend(block=(0, 8))._block()


def test_frame_params_layout():
    s = load_scene("sphere")
    cam = frame(s, 64, 48)

    class P:
        scene = s

    p = fast.FastBackend.params(P, cam)
    assert p.dtype == np.float32 and p.shape == (28,)  # struct FrameParams in fast.cu
    assert p[20] == np.float32(s.ray_epsilon)


def test_rows_checked():
    with pytest.raises(RtbenchError, match="rows"):
        row_range((5, 3), 10)
    assert row_range(None, 10) == (0, 10)


@pytest.fixture(scope="module")
def prepped():
    cache = {}

    def get(spec, builder="binned"):
        if (spec, builder) not in cache:
            s = _scene(spec)
            cache[spec, builder] = (s, fast.FastBackend(builder=builder).prepare(s))
        return cache[spec, builder]

    return get


@needs_gpu
@pytest.mark.parametrize("res", [(640, 480), (1920, 1080)], ids=["640x480", "1920x1080"])
@pytest.mark.parametrize("spec", ["sphere", "cow", "stanford-bunny", "plane:32768"])
def test_agrees_with_embree(spec, res, reference):
    r = compare.compare(fast.FastBackend(), reference, _scene(spec), *res)
    assert r["passed"], r["failures"]


@needs_gpu
def test_frame_and_rays_like_embree(prepped, reference):
    s, prep = prepped("cow")
    w, h = 320, 240
    cam = frame(s, w, h)
    ref = reference.render(reference.prepare(s), cam, w, h)
    be = fast.FastBackend(count=False)
    f = be.render(prep, cam, w, h)
    assert shading.psnr(ref.image, f.image) >= compare.PSNR_MIN_DB
    o, d = cam.rays(w, h)
    hits = be.trace(prep, o, d)
    ref_hits = reference.trace(reference.prepare(s), o, d)
    assert compare.agreement(ref_hits, hits)["hit_agreement"] >= compare.THRESHOLDS["hit_agreement"]
    assert f.counters["hits"] == int((hits.tri >= 0).sum())
    assert f.rays == w * h + f.counters["shadow_rays"]


@needs_gpu
def test_counters_from_the_counting_build(prepped):
    s, prep = prepped("cow")
    f = fast.FastBackend().render(prep, frame(s, 320, 240), 320, 240)
    assert f.counters["nodes_visited"] > 0 and f.counters["tris_tested"] > 0


@needs_gpu
def test_split_rows_reassemble(prepped):
    s, prep = prepped("cow")
    be = fast.FastBackend()
    cam = frame(s, 200, 150)
    full = be.render(prep, cam, 200, 150)
    parts = [be.render(prep, cam, 200, 150, rows=r) for r in ((0, 70), (70, 150))]
    assert np.array_equal(np.concatenate([p.image for p in parts]), full.image)
    assert sum(p.counters["hits"] for p in parts) == full.counters["hits"]


@needs_gpu
def test_timings_and_heat(prepped):
    s, prep = prepped("sphere")
    f = fast.FastBackend().render(prep, frame(s, 128, 96), 128, 96)
    for k in ("frame_ms", "download_ms", "end_to_end_ms"):
        assert f.timings[k] >= 0
    assert f.heat.shape == (96, 128) and f.heat.sum() == f.counters["nodes_visited"] + f.counters["tris_tested"]
    assert set(prep.timings) >= {"build_ms", "upload_ms"}


@needs_gpu
def test_device_layouts_equal_the_host_ones(reference):
    """What prepare() puts on the GPU is host_layouts' (what the CPU tests of fast.cu run on):
    NODE4 from to_node4, TRI_VERTS in leaf order made and flagged by make_tris/mark_leaf_ends."""
    s = _scene("stanford-bunny")
    b = bvhmod.build(s)
    prep = fast.FastBackend().prepare(s, bvh=b)
    nodes, tris = host_layouts(s, b)
    assert prep.data["nodes4"].get().tobytes() == nodes
    assert prep.data["tris"].get().tobytes() == tris


@needs_gpu
@pytest.mark.parametrize("builder", ["lbvh", "lbvh-treelet"])
@pytest.mark.parametrize("spec", ["sphere", "cow", "plane:32768"])
def test_lbvh_builder_agrees_with_embree(spec, builder, reference):
    r = compare.compare(fast.FastBackend(builder=builder), reference, _scene(spec), 640, 480)
    assert r["passed"], r["failures"]


@needs_gpu
def test_occluded_and_empty(prepped):
    s, prep = prepped("sphere")
    be = fast.FastBackend()
    assert be.trace(prep, np.zeros((0, 3)), np.zeros((0, 3))).t.shape == (0,)
    o = np.array([[0, 5, 0], [0, 5, 0]], np.float32)
    d = np.array([[0, -1, 0], [0, 1, 0]], np.float32)
    assert be.occluded(prep, o, d, np.array([100, 100], np.float32)).tolist() == [True, False]
    assert be.occluded(prep, o, d, np.array([1, 100], np.float32)).tolist() == [False, False]


@needs_gpu
def test_out_of_memory_is_one_line():
    from rtbench.tracers.cuda import alloc

    with pytest.raises(RtbenchError, match="GPU out of memory"):
        alloc((1 << 40,), np.float32, "too much")


# ---- fast.cu itself, run on the CPU: compiled with g++ over a shim of the CUDA built-ins (one
# lane per warp), each pixel through mega_pixel and the primary rays through traverse(). This
# checks every traversal path's logic where no GPU is; timing and warp behaviour need the device.

SHIM = r"""
#include <cmath>
#include <algorithm>
using std::min;
using std::max;
#include <cstring>
#include <cstdio>
#include <cstdlib>
#include <vector>
#define __device__
#define __global__
#define __forceinline__ inline
#define __restrict__ __restrict
struct float3 { float x, y, z; };
struct float4 { float x, y, z, w; };
struct int4 { int x, y, z, w; };
struct int2 { int x, y; };
struct uint3 { unsigned x, y, z; };
static inline float3 make_float3(float a, float b, float c) { return {a, b, c}; }
static inline float4 make_float4(float a, float b, float c, float d) { return {a, b, c, d}; }
static inline int4 make_int4(int a, int b, int c, int d) { return {a, b, c, d}; }
static inline int2 make_int2(int a, int b) { return {a, b}; }
template <class T> static inline T __ldg(const T* p) { return *p; }
static inline float __int_as_float(int i) { float f; memcpy(&f, &i, 4); return f; }
static inline float __uint_as_float(unsigned i) { float f; memcpy(&f, &i, 4); return f; }
static inline int __float_as_int(float f) { int i; memcpy(&i, &f, 4); return i; }
static inline unsigned __float_as_uint(float f) { unsigned i; memcpy(&i, &f, 4); return i; }
static inline float __fadd_rn(float a, float b) { return a + b; }
static inline float __fsub_rn(float a, float b) { return a - b; }
static inline float __fmul_rn(float a, float b) { return a * b; }
static inline float __fdiv_rn(float a, float b) { return a / b; }
static inline float __fsqrt_rn(float a) { return sqrtf(a); }
static inline unsigned __activemask() { return 1u; }
static inline bool __any_sync(unsigned, bool p) { return p; }
static inline unsigned __ballot_sync(unsigned, bool p) { return p ? 1u : 0u; }
template <class T> static inline T __shfl_sync(unsigned, T v, int) { return v; }
static inline int __popc(unsigned v) { return __builtin_popcount(v); }
static inline int __ffs(unsigned v) { return __builtin_ffs(v); }
static inline void __syncwarp() {}
static inline long long clock64() { return 0; }
static inline unsigned atomicAdd(unsigned* p, unsigned v) { unsigned o = *p; *p += v; return o; }
static uint3 threadIdx, blockIdx, blockDim, gridDim;
"""

SLURP_FN = r"""
static std::vector<char> slurp(const char* path) {
    FILE* f = fopen(path, "rb");
    fseek(f, 0, SEEK_END);
    long n = ftell(f);
    fseek(f, 0, SEEK_SET);
    std::vector<char> b(n);
    if (n && fread(b.data(), 1, n, f) != (size_t)n) exit(3);
    fclose(f);
    return b;
}
"""  # a driver's file reader (test_cuda_effects_mega's drivers too)

SLURP = '#include "fast.cu"\n' + SLURP_FN

DRIVER = SLURP + r"""
int main(int argc, char** argv) {
    std::vector<char> nodes = slurp(argv[1]), tris = slurp(argv[2]), params = slurp(argv[3]);
    int w = atoi(argv[4]), h = atoi(argv[5]);
    const FrameParams fp = load_params((const float*)params.data());
    std::vector<unsigned char> img(3 * w * h);
    std::vector<int> tri(w * h);
    std::vector<float> t(w * h);
    for (int y = 0; y < h; ++y)
        for (int x = 0; x < w; ++x) {
            bool hit = false, shadow = false;
            mega_pixel((const Node4*)nodes.data(), (const float4*)tris.data(), fp, x, y, 0, w, h, img.data(), nullptr, hit, shadow);
            float3 o, d;
            make_ray(fp.cam, x, y, w, h, o, d);
            int nv = 0, nt = 0;
            Hit hh = traverse<false>((const Node4*)nodes.data(), (const float4*)tris.data(), make(o, d), INF, nv, nt);
            t[y * w + x] = hh.t;
            tri[y * w + x] = hh.k >= 0 ? tri_id((const float4*)tris.data(), hh.k) : -1;
        }
    FILE* f = fopen(argv[6], "wb");
    fwrite(img.data(), 1, img.size(), f);
    fwrite(tri.data(), 4, tri.size(), f);
    fwrite(t.data(), 4, t.size(), f);
    fclose(f);
    return 0;
}
"""

GXX = __import__("shutil").which("g++")


def host_layouts(scene, b):
    """What prepare() puts on the GPU, built on the host: NODE4 nodes, TRI_VERTS triangles in
    leaf order with the last of each leaf flagged (bytes of each)."""
    t = scene.triangles[b.tri_order]
    tv = np.zeros(len(t), TRI_VERTS)
    tv["v0"][:, :3], tv["v1"][:, :3], tv["v2"][:, :3] = t[:, 0], t[:, 1], t[:, 2]
    tv["v0"][:, 3] = b.tri_order.astype(np.int32).view(np.float32)
    leaf = b.nodes["count"] > 0
    last = b.nodes["left_first"][leaf] + b.nodes["count"][leaf] - 1
    tv["v0"].view(np.uint32)[last, 3] |= np.uint32(0x80000000)
    return to_node4(b.nodes).tobytes(), tv.tobytes()


def host_program(tmp_path, s, driver, w, h):
    """fast.cu compiled for the CPU around DRIVER, its inputs for scene S at WxH written beside it
    (nodes.bin, tris.bin, params.bin): (executable, camera)."""
    nodes, tris = host_layouts(s, bvhmod.build(s))
    cam = frame(s, w, h)

    class P:
        scene = s

    (tmp_path / "nodes.bin").write_bytes(nodes)
    (tmp_path / "tris.bin").write_bytes(tris)
    (tmp_path / "params.bin").write_bytes(fast.FastBackend.params(P, cam).tobytes())
    return compile_host(tmp_path, driver), cam


def compile_host(tmp_path, driver):
    """fast.cu (or the .cu DRIVER includes) around DRIVER, built for the CPU with g++ over SHIM:
    the executable."""
    import subprocess
    from pathlib import Path

    (tmp_path / "shim.h").write_text(SHIM, encoding="utf-8")
    (tmp_path / "drv.cpp").write_text(driver, encoding="utf-8")
    exe = tmp_path / "drv"
    r = subprocess.run([GXX, "-std=c++17", "-O1", "-ffp-contract=off", "-w", "-I", str(Path(fast.__file__).parent),
                        "-include", str(tmp_path / "shim.h"), "-o", str(exe), str(tmp_path / "drv.cpp")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    return exe


@pytest.mark.skipif(GXX is None, reason="g++ not on PATH")
def test_kernel_source_on_the_cpu(tmp_path, reference):
    import subprocess

    from rtbench.tracers.base import Hits

    s = _scene("cow")
    w, h = 96, 72
    exe, cam = host_program(tmp_path, s, DRIVER, w, h)
    out = tmp_path / "out.bin"
    subprocess.run([str(exe), *(str(tmp_path / f) for f in ("nodes.bin", "tris.bin", "params.bin")), str(w),
                    str(h), str(out)], check=True, timeout=300)
    raw = out.read_bytes()
    n = w * h
    img = np.frombuffer(raw[:3 * n], np.uint8).reshape(h, w, 3)
    tri = np.frombuffer(raw[3 * n:7 * n], np.int32)
    t = np.frombuffer(raw[7 * n:], np.float32)
    o, d = cam.rays(w, h)
    pr = reference.prepare(s)
    ref = reference.trace(pr, o, d)
    hits = Hits(t, tri, t, t)
    agree = compare.agreement(ref, hits)
    assert agree["hit_agreement"] >= compare.THRESHOLDS["hit_agreement"]
    assert agree["t_rel_err_p99"] <= compare.THRESHOLDS["t_rel_err_p99"]
    assert shading.psnr(reference.render(pr, cam, w, h).image, img) >= compare.PSNR_MIN_DB


RAYS_DRIVER = SLURP + r"""
int main(int argc, char** argv) {  // nodes tris rays(o, d, tmax: 7 floats each) out(t..., tri id...)
    std::vector<char> nodes = slurp(argv[1]), tris = slurp(argv[2]), rays = slurp(argv[3]);
    const float* R = (const float*)rays.data();
    int n = (int)(rays.size() / 28);
    std::vector<float> t(n);
    std::vector<int> k(n);
    for (int i = 0; i < n; ++i) {
        int nv = 0, nt = 0;
        Ray r = make(make_float3(R[7 * i], R[7 * i + 1], R[7 * i + 2]), make_float3(R[7 * i + 3], R[7 * i + 4], R[7 * i + 5]));
        Hit h = traverse<false>((const Node4*)nodes.data(), (const float4*)tris.data(), r, R[7 * i + 6], nv, nt);
        t[i] = h.t;
        k[i] = h.k >= 0 ? tri_id((const float4*)tris.data(), h.k) : -1;
    }
    FILE* f = fopen(argv[4], "wb");
    fwrite(t.data(), 4, n, f);
    fwrite(k.data(), 4, n, f);
    fclose(f);
    return 0;
}
"""


class HostKernel:
    """fast.cu's traversal for one variant compiled for the CPU (g++, no FMA contraction: the GPU
    does not contract its _rn intrinsics either), behind the backend interface test_numerics uses."""

    name, kind = "cuda-host", "cpu"
    own_bvh = False  # the contract test_numerics' helpers read (rtbench.tracers.base.Backend)

    def __init__(self, tmp):
        self.dir = tmp
        compile_host(tmp, RAYS_DRIVER)

    def prepare(self, scene, bvh=None, builder="binned"):
        nodes, tris = host_layouts(scene, bvh or bvhmod.build(scene))
        (self.dir / "nodes.bin").write_bytes(nodes)
        (self.dir / "tris.bin").write_bytes(tris)
        return scene

    def trace(self, prep, o, d, tmax=None):
        import subprocess

        from rtbench.tracers.base import Hits

        n = len(o)
        tm = np.full(n, np.inf, np.float32) if tmax is None else np.broadcast_to(np.float32(tmax), (n,))
        rays = np.concatenate([np.float32(o).reshape(n, 3), np.float32(d).reshape(n, 3), np.float32(tm)[:, None]], 1)
        (self.dir / "rays.bin").write_bytes(np.ascontiguousarray(rays, np.float32).tobytes())
        subprocess.run([str(self.dir / f) for f in ("drv", "nodes.bin", "tris.bin", "rays.bin", "out.bin")],
                       check=True, timeout=300)
        raw = (self.dir / "out.bin").read_bytes()
        t = np.frombuffer(raw[:4 * n], np.float32).copy()
        return Hits(t, np.frombuffer(raw[4 * n:], np.int32).copy(), t, t)


@pytest.mark.skipif(GXX is None, reason="g++ not on PATH")
def test_default_kernel_is_watertight_on_the_cpu(tmp_path):
    """issue 7 in CI: the kernel's own source, on the rays of tests/test_numerics.py
    (shared edges and vertices, rays parallel to faces, origins on box faces): no leaks."""
    import test_numerics as tn

    from rtbench.core.scenes import sphere

    k = HostKernel(tmp_path)
    for s in (sphere(), _scene("cow")):
        assert tn.leaks(k, s)[0] == 0, s.name
    tn.test_rays_parallel_to_faces(k)
    tn.test_axis_aligned_rays_from_box_faces(k)


REFINE_DRIVER = '#include "refine.cu"\n' + SLURP_FN + r"""
int main(int argc, char** argv) {  // nodes tris params w h step tol compact out: the refine kernels
    std::vector<char> nodes = slurp(argv[1]), tris = slurp(argv[2]), params = slurp(argv[3]);
    int w = atoi(argv[4]), h = atoi(argv[5]), step = atoi(argv[6]), tol = atoi(argv[7]), compact = atoi(argv[8]);
    int gw = (w - 2 + step) / step + 1, gh = (h - 2 + step) / step + 1;
    std::vector<unsigned char> grid_rgb(3 * gw * gh), grid_cls(gw * gh), img(3 * w * h);
    std::vector<int> queue(w * h);
    unsigned ctr[4] = {0, 0, 0, 0};
    blockDim = {1, 1, 1};
    threadIdx = {0, 0, 0};
    for (int i = 0; i < gw * gh; ++i) {
        blockIdx = {(unsigned)i, 0, 0};
        refine_coarse((const Node4*)nodes.data(), (const float4*)tris.data(), (const float*)params.data(), w, h, step, gw, gh,
                      grid_rgb.data(), grid_cls.data(), ctr);
    }
    for (int y = 0; y < h; ++y)
        for (int x = 0; x < w; ++x) {
            blockIdx = {(unsigned)x, (unsigned)y, 0};
            if (compact)
                refine_mark(w, h, step, gw, gh, tol, grid_rgb.data(), grid_cls.data(), img.data(), ctr, queue.data());
            else
                refine_fine((const Node4*)nodes.data(), (const float4*)tris.data(), (const float*)params.data(), w, h, step, gw, gh,
                            tol, grid_rgb.data(), grid_cls.data(), img.data(), ctr);
        }
    if (compact) {  // one single-thread block per queued pixel: each block's loop runs once
        gridDim = {ctr[2], 1, 1};
        for (unsigned k = 0; k < ctr[2]; ++k) {
            blockIdx = {k, 0, 0};
            refine_trace((const Node4*)nodes.data(), (const float4*)tris.data(), (const float*)params.data(), w, h, queue.data(),
                         img.data(), ctr);
        }
    }
    FILE* f = fopen(argv[9], "wb");
    fwrite(img.data(), 1, img.size(), f);
    fwrite(ctr, 4, 3, f);
    fclose(f);
    return 0;
}
"""


@pytest.mark.skipif(GXX is None, reason="g++ not on PATH")
def test_refine_kernels_on_the_cpu(tmp_path, reference):
    """refine.cu's coarse-to-fine passes, run on the CPU: step 1 traces every pixel once (a frame that
    passes the Embree check), step 4 a fraction of them and stays close to it, as rtbench.core.refine;
    the compacted form (queue, then refine_trace) gives the same image and counts."""
    import subprocess

    s = _scene("cow")
    w, h = 96, 72
    exe, cam = host_program(tmp_path, s, REFINE_DRIVER, w, h)

    def run(step, compact=0):
        out = tmp_path / f"out{step}.bin"
        subprocess.run([str(exe), *(str(tmp_path / f) for f in ("nodes.bin", "tris.bin", "params.bin")), str(w),
                        str(h), str(step), "12", str(compact), str(out)], check=True, timeout=300)
        raw = out.read_bytes()
        return np.frombuffer(raw[:3 * w * h], np.uint8).reshape(h, w, 3), np.frombuffer(raw[3 * w * h:], np.uint32)

    full, ctr1 = run(1)
    assert ctr1[0] == w * h  # every pixel traced once, in the coarse pass
    assert shading.psnr(reference.render(reference.prepare(s), cam, w, h).image, full) >= compare.PSNR_MIN_DB
    img4, ctr4 = run(4)
    assert ctr4[0] < 0.6 * w * h and shading.psnr(full, img4) > 35
    img4c, ctr4c = run(4, compact=1)
    gw, gh = (w - 2 + 4) // 4 + 1, (h - 2 + 4) // 4 + 1
    assert np.array_equal(img4c, img4) and list(ctr4c[:2]) == list(ctr4[:2]) and ctr4c[2] == ctr4[0] - gw * gh


@needs_gpu
def test_refine_on_the_gpu(prepped):
    """FastBackend.render_refined: step 1 is render()'s frame exactly; step 4 traces a fraction of
    the rays, stays close, and rtbench.core.refine compares it on GPU time."""
    from rtbench.core import refine

    s, prep = prepped("cow")
    be = fast.FastBackend()
    cam = frame(s, 320, 240)
    full = be.render(prep, cam, 320, 240)
    one = be.render_refined(prep, cam, 320, 240, 1)
    assert np.array_equal(one["image"], full.image) and one["primary_rays"] == 320 * 240
    # traced in place or from the compacted queue: the same frame, the same rays
    a, b = (be.render_refined(prep, cam, 320, 240, 4, compact=c) for c in (False, True))
    assert np.array_equal(a["image"], b["image"]) and (a["primary_rays"], a["shadow_rays"]) == (
        b["primary_rays"], b["shadow_rays"])
    rows = refine.compare_refined(be, prep, cam, 320, 240, steps=(4,), repeats=2)
    assert rows[0]["timing"] == "gpu" and rows[0]["ray_fraction"] < 0.6 and rows[0]["psnr_db"] > 35


# ---- the 4-wide collapse on the device (upload.cu: node4_mark, node4_emit; fast.node4_device):
# the kernels' own source run on the CPU over level-ordered trees must give to_node4's bytes.

COLLAPSE_DRIVER = '#include "upload.cu"\n' + SLURP_FN + r"""
int main(int argc, char** argv) {  // nodes.bin starts.bin out.bin: node4_mark, the exclusive scan, node4_emit
    std::vector<char> nb = slurp(argv[1]), sb = slurp(argv[2]);
    const BVHNode* nodes = (const BVHNode*)nb.data();
    int m = (int)(nb.size() / sizeof(BVHNode)), levels = (int)(sb.size() / 4);
    std::vector<int> wide(m), widx(m);
    blockDim = {1, 1, 1};
    threadIdx = {0, 0, 0};
    for (int i = 0; i < m; ++i) { blockIdx = {(unsigned)i, 0, 0}; node4_mark(nodes, m, (const int*)sb.data(), levels, wide.data()); }
    int w = 0;
    for (int i = 0; i < m; ++i) { widx[i] = w; w += wide[i]; }
    std::vector<Node4> out(w);
    for (int i = 0; i < m; ++i) { blockIdx = {(unsigned)i, 0, 0}; node4_emit(nodes, m, wide.data(), widx.data(), out.data()); }
    FILE* f = fopen(argv[3], "wb");
    fwrite(out.data(), sizeof(Node4), w, f);
    fclose(f);
    return 0;
}
"""


def level_starts(nodes) -> np.ndarray:
    """The first slot of each depth of a level-ordered BVH (the LBVH's emission order)."""
    from rtbench.core.bvh.stats import depths

    d = depths(nodes)
    assert (np.diff(d) >= 0).all(), "not in level order"
    return np.concatenate([[0], np.cumsum(np.bincount(d))[:-1]]).astype(np.int32)


def _level_ordered_trees():
    """LBVH trees (lbvh.reference: level order) of several scenes, and a one-leaf tree."""
    from rtbench.tracers.cuda import lbvh

    out = {}
    for spec in ("sphere", "cow", "plane:2048", "stanford-bunny"):
        s = _scene(spec)
        out[spec] = lbvh.reference(s.triangles)[0]
    out["one-leaf"] = lbvh.reference(load_scene("plane:2").triangles[:2])[0]
    return out


@pytest.mark.skipif(GXX is None, reason="g++ not on PATH")
def test_collapse_kernels_equal_to_node4_on_the_cpu(tmp_path):
    import subprocess

    exe = compile_host(tmp_path, COLLAPSE_DRIVER)
    for name, nodes in _level_ordered_trees().items():
        (tmp_path / "nodes.bin").write_bytes(nodes.tobytes())
        (tmp_path / "starts.bin").write_bytes(level_starts(nodes).tobytes())
        subprocess.run([str(exe), str(tmp_path / "nodes.bin"), str(tmp_path / "starts.bin"), str(tmp_path / "out.bin")],
                       check=True, timeout=300)
        assert (tmp_path / "out.bin").read_bytes() == to_node4(nodes).tobytes(), name


@needs_gpu
@pytest.mark.parametrize("builder", ["lbvh", "lbvh-treelet"])
@pytest.mark.parametrize("spec", ["sphere", "cow", "plane:32768", "stanford-bunny"])
def test_gpu_collapse_equals_host_collapse(spec, builder):
    """prepare()'s 4-wide BVH of a GPU-built tree, collapsed on the device, is to_node4's of the same
    binary tree byte for byte; its traversal gives the host collapse's hits (same triangles, same
    t); the device's SAH statistics are the host's."""
    import cupy

    from rtbench.core.bvh.layout import BVH_NODE
    from rtbench.core.bvh.stats import bvh_stats

    s = _scene(spec)
    be = fast.FastBackend(builder=builder, count=False)
    prep = be.prepare(s)
    binary = prep.data["nodes32"].get().view(BVH_NODE).reshape(-1)
    host4 = to_node4(binary)
    assert prep.data["nodes4"].get().tobytes() == host4.tobytes()
    st = bvh_stats(binary)
    assert prep.bvh_stats == pytest.approx(st, rel=1e-6)
    assert set(prep.timings) >= {"build_ms", "upload_ms", "collapse_ms", "prepare_ms"}
    cam = frame(s, 320, 240)
    o, d = cam.rays(320, 240)
    gpu = be.trace(prep, o, d)
    host_prep = type(prep)(s, dict(prep.data, nodes4=cupy.asarray(host4.view(np.float32).reshape(-1, 28))),
                           prep.timings, prep.bvh_stats)
    ref = be.trace(host_prep, o, d)
    assert np.array_equal(gpu.tri, ref.tri) and np.array_equal(gpu.t, ref.t)


@needs_gpu
def test_made_by_the_registry_warm():
    """tracers.get("cuda") pays the process's one-time costs: the first prepare of a scene with
    either GPU builder compiles nothing (the big-scenes run's first time to first frame is the
    scene's, not NVRTC's)."""
    from rtbench.core import compiling
    from rtbench.tracers.cuda import lbvh

    b = tracers.get("cuda")
    assert lbvh._WARM >= {False, True}
    t = compiling.seconds()
    s = load_scene("plane:512")
    for builder in b.device_builders:
        b.render(b.prepare(s, builder=builder), frame(s, 16, 16), 16, 16)
    assert compiling.seconds() == t


def test_warm_up_scene_goes_up_indexed():
    """warm_up's plane:8 takes upload_triangles' indexed path (the corners gathered on the GPU), so
    the gather's first compile is the warm-up's, not a scene's."""
    from rtbench.core.scenes import plane

    assert fast._indexed(plane(8))
