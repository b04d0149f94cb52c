"""`cuda`: the fast GPU backend (fast.cu), and its GPU BVH builder (lbvh).

Same rays (make_ray), same traversal semantics and the same shading as tracers/numba_cpu.py;
what differs is how: 64-byte Aila-Laine nodes or a 4-wide BVH read as float4 through __ldg,
leaf-ordered triangles with a last-in-leaf flag, Moeller-Trumbore or the watertight test, the
if-if or the while-while loop, any-hit shadow rays, and a choice of frame kernels (``mode``): one megakernel, split kernels (primary + shade + compacted shadow
queue, then shadow rays), or persistent threads. Each optimisation is a compile-time switch, so
scripts/bench_fast.py can time every step against the one before; VARIANTS names them and
DEFAULT is the one measurement favoured (docs/fast-kernel-notes.md).

Builders: "binned" / "thesis" (CPU, rtbench.core.bvh) or "lbvh" / "lbvh-treelet" (on the GPU,
tracers/cuda/lbvh.py), from ``FastBackend(builder=...)`` or ``prepare(..., builder=...)``.

Timings: Prepared.timings build_ms (CPU builder, or the GPU LBVH), upload_ms (upload plus the
device-side layout conversion); Frame.timings frame_ms (CUDA events around the frame's kernels,
launched behind a short GPU-side gate so Python's launch gaps are not timed), download_ms,
end_to_end_ms. Counters hits and shadow_rays come from the timed frame (one atomic per warp);
nodes_visited and tris_tested from a separately compiled -DCOUNTERS build, run after the timed
one when ``count`` is on (nodes_visited counts node fetches: one 64-byte node tests two boxes).
"""

from __future__ import annotations

import time

import numpy as np

from rtbench.core import bvh as bvhmod
from rtbench.core.bvh.flatten import to_node64
from rtbench.core.bvh.layout import NODE64

# fast.cu struct Node4, 112 bytes: the four children's boxes as lo/hi vectors per axis, then the
# four child references (>= 0 inner node, < 0 ~first triangle of a leaf).
NODE4 = np.dtype([("lox", "<f4", (4,)), ("hix", "<f4", (4,)), ("loy", "<f4", (4,)), ("hiy", "<f4", (4,)),
                  ("loz", "<f4", (4,)), ("hiz", "<f4", (4,)), ("child", "<i4", (4,))])
assert NODE4.itemsize == 112
# fast.cu struct Node8, 224 bytes: the same with eight slots (three binary levels in one node).
NODE8 = np.dtype([(f, "<f4", (8,)) for f in ("lox", "hix", "loy", "hiy", "loz", "hiz")] + [("child", "<i4", (8,))])
assert NODE8.itemsize == 224
from rtbench.core.camera import AMBIENT, BACKGROUND, check_resolution
from rtbench.core.errors import RtbenchError
from rtbench.core.refine import check_step

from ..base import Backend, Frame, Hits, Prepared
from . import GATE_CYCLES, alloc, device_info, load_module, row_range, timed, to_device, upload_rays
from . import gate as _gate
from . import unavailable as _unavailable

F32 = np.float32
I32 = np.int32
TRACE_BLOCK = 128
MODES = ("mega", "split", "persistent")
BUILDERS = ("binned", "thesis", "lbvh", "lbvh-treelet")

# Compile-time switches of fast.cu (see its header), the register cap and the frame kernel.
SWITCHES = ("NODE32", "WIDE", "WHILE_WHILE", "WATERTIGHT", "DEFER_DIV", "STACK_T", "SHADOW_ANY", "FMA_SLAB",
            "SHADOW_FROM_LIGHT")
_BASE = {"NODE32": 1, "WIDE": 0, "WHILE_WHILE": 0, "WATERTIGHT": 0, "DEFER_DIV": 0, "STACK_T": 1, "SHADOW_ANY": 1,
         "FMA_SLAB": 0, "SHADOW_FROM_LIGHT": 0, "maxrreg": 0, "mode": "mega"}
_N64 = dict(_BASE, NODE32=0)
_W4 = dict(_BASE, NODE32=0, WIDE=1)
VARIANTS = {
    # measured in results/fast-kernel/run1-e5a510a.json (same names, same switches)
    "node32": dict(_BASE),  # the plain megakernel: 32-byte nodes, struct loads, stack traversal
    "node64": _N64,  # 64-byte Aila-Laine nodes, float4 __ldg, flagged leaf triangles, if-if loop
    "whilewhile": dict(_N64, WHILE_WHILE=1),
    "whilewhile-nostackt": dict(_N64, WHILE_WHILE=1, STACK_T=0),
    "whilewhile-shadowclosest": dict(_N64, WHILE_WHILE=1, SHADOW_ANY=0),
    "split": dict(_N64, WHILE_WHILE=1, mode="split"),
    "persistent": dict(_N64, WHILE_WHILE=1, mode="persistent"),
    "watertight": dict(_N64, WHILE_WHILE=1, WATERTIGHT=1),
    # written after that run, for the next one (scripts/bench_fast.py times them all)
    "node64-nostackt": dict(_N64, STACK_T=0),
    "node64-nodiv": dict(_N64, DEFER_DIV=1),
    "node64-shadowclosest": dict(_N64, SHADOW_ANY=0),
    "node64-regs40": dict(_N64, maxrreg=40),
    "node64-regs32": dict(_N64, maxrreg=32),
    "node64-split": dict(_N64, mode="split"),
    "node64-persistent": dict(_N64, mode="persistent"),
    "node64-watertight": dict(_N64, WATERTIGHT=1),
    "node64-watertight-nostackt": dict(_N64, WATERTIGHT=1, STACK_T=0),
    "wide4": _W4,
    "wide4-nostackt": dict(_W4, STACK_T=0),
    "wide4-nodiv": dict(_W4, DEFER_DIV=1),
    "wide4-watertight": dict(_W4, WATERTIGHT=1),
    "wide4-watertight-nostackt": dict(_W4, WATERTIGHT=1, STACK_T=0),
    "wide4-nodiv-nostackt": dict(_W4, DEFER_DIV=1, STACK_T=0),
    "wide4-regs40": dict(_W4, maxrreg=40),
    # the slab planes as one FMA on o * inv (the form of every variant above until 8df625d): its cost
    "wide4-watertight-nostackt-fmaslab": dict(_W4, WATERTIGHT=1, STACK_T=0, FMA_SLAB=1),
    "wide4-nodiv-nostackt-fmaslab": dict(_W4, DEFER_DIV=1, STACK_T=0, FMA_SLAB=1),
    # 8-wide nodes, three binary levels each (not timed yet: CPU emulation only, see the notes)
    "wide8-watertight-nostackt": dict(_W4, WIDE=8, WATERTIGHT=1, STACK_T=0),
    "wide8-nodiv-nostackt": dict(_W4, WIDE=8, DEFER_DIV=1, STACK_T=0),
    "wide8-watertight-nostackt-fromlight": dict(_W4, WIDE=8, WATERTIGHT=1, STACK_T=0, SHADOW_FROM_LIGHT=1),
    # shadow segments walked from the light end (not timed yet: CPU emulation only, see the notes)
    "wide4-watertight-nostackt-fromlight": dict(_W4, WATERTIGHT=1, STACK_T=0, SHADOW_FROM_LIGHT=1),
}
# results/fast-kernel/bench-2709cb3.json: 4-wide BVH without stacked entry distances, with the
# watertight test (Embree's hit counts exactly; within 4-7% of the fastest, the non-watertight
# wide4-nodiv-nostackt), 8x16 blocks (3% faster than 8x8 on cow and bunny); bench-413f013.json:
# shadow segments walked from the light, the same image, 3-5% faster on cow and bunny (sphere -2%,
# plane +1%); 8-wide nodes 23-30% slower. docs/fast-kernel-notes.md
DEFAULT = "wide4-watertight-nostackt-fromlight"
DEFAULT_BLOCK = (8, 16)
# Coarse to fine: the refined pixels traced in place (refine_fine: measured on the GPU,
# results/gpu-refine, x0.60-1.08 of a full frame) or compacted into a queue and traced densely
# (refine_mark + refine_trace: checked on the CPU, not yet run on a GPU; make it the default once
# bench_fast.py --sections refine says it is faster).
REFINE_COMPACT = False
# The gate before an effects trace launch timed on its own: the launch's host work, no more.
EFFECTS_GATE_CYCLES = 20_000


def unavailable() -> str | None:
    return _unavailable()


def variant_options(v: dict, counters: bool = False) -> tuple:
    opts = tuple(f"-D{k}={int(v[k])}" for k in SWITCHES)
    if v.get("maxrreg"):
        opts += (f"--maxrregcount={int(v['maxrreg'])}",)
    return opts + (("-DCOUNTERS=1",) if counters else ())


def to_wide(nodes: np.ndarray, width: int = 4) -> np.ndarray:
    """BVH_NODE (binary, children adjacent) -> NODE4 / NODE8 (fast.cu struct Node4 / Node8):
    every inner node at a depth divisible by log2(width) becomes a wide node whose children are
    its descendants that many levels down (a leaf met earlier stays itself). An empty slot's box
    is lo = hi = +inf: every slab then misses it (an inverted box would not: the slab test orders
    each axis's two distances). Leaf references are ~first."""
    levels = {4: 2, 8: 3}.get(width)
    if levels is None:
        raise RtbenchError(f"no {width}-wide layout; valid: 4, 8")
    inner = nodes["count"] == 0
    lf = nodes["left_first"].astype(np.int64)
    n = len(nodes)
    depth = np.zeros(n, np.int64)
    front = np.array([0]) if inner[0] else np.zeros(0, np.int64)
    while len(front):  # parents come before children: level by level, vectorised
        c = lf[front]
        depth[c] = depth[c + 1] = depth[front] + 1
        kids = np.concatenate([c, c + 1])
        front = kids[inner[kids]]
    wide = np.flatnonzero(inner & (depth % levels == 0)) if inner[0] else np.array([0])
    widx = np.full(n, -1, np.int64)
    widx[wide] = np.arange(len(wide))
    out = np.zeros(len(wide), NODE4 if width == 4 else NODE8)
    if not inner[0]:  # the root is a leaf
        slots = [np.array([0])] + [np.array([-1])] * (width - 1)
    else:
        slots = [lf[wide], lf[wide] + 1]
        for _ in range(levels - 1):  # open every inner slot into its two children
            nxt = []
            for k in slots:
                kk = np.maximum(k, 0)
                open_ = (k >= 0) & inner[kk]
                nxt.append(np.where(open_, lf[kk], k))
                nxt.append(np.where(open_, lf[kk] + 1, -1))
            slots = nxt
    for j, k in enumerate(slots):
        ok = k >= 0
        kk = np.where(ok, k, 0)
        for a, ax in enumerate("xyz"):
            out["lo" + ax][:, j] = np.where(ok, nodes["bmin"][kk, a], np.inf)
            out["hi" + ax][:, j] = np.where(ok, nodes["bmax"][kk, a], np.inf)
        out["child"][:, j] = np.where(~ok, 0, np.where(inner[kk], widx[kk], ~lf[kk]))
    return out


class FastBackend(Backend):
    name = "cuda"
    kind = "gpu"
    effects_device = True  # render_effects(): every bounce on the GPU (tracers/cuda/effects.py)
    requires = ("cupy-cuda12x|cupy-cuda13x|cupy",)
    error_modules = ("cupy", "cupy_backends")
    counts = True
    device_builders = ("lbvh", "lbvh-treelet")  # tracers/cuda/lbvh.py
    counts_switch = True
    block_shape = True
    native_refine = True
    split_gpus = True
    split_rows = True
    timed_occlusion = True
    # The default layout, from rtbench.core.bvh.layout's NODE4 and fast.cu's loads (no measurement).
    memory_note = ("the fast layout reads one 112-B 4-wide node (the four children's boxes and links, all "
                   "used) per inner node visited and a 48-B triangle of three float4 (v0, e1, e2; v0.w "
                   "holds the id and the last-in-leaf flag, 40 B used)")

    unavailable = staticmethod(unavailable)

    def __init__(self, builder: str | None = None, variant=DEFAULT, block=DEFAULT_BLOCK, count: bool = True):
        self.variant_name = variant if isinstance(variant, str) else "custom"
        if isinstance(variant, str):
            if variant not in VARIANTS:
                raise RtbenchError(f"unknown cuda variant '{variant}'; valid: {', '.join(VARIANTS)}")
            variant = VARIANTS[variant]
        self.variant = dict(_BASE, **variant)
        if self.variant["mode"] not in MODES:
            raise RtbenchError(f"unknown frame mode '{self.variant['mode']}'; valid: {', '.join(MODES)}")
        if builder is not None and builder not in BUILDERS:
            raise RtbenchError(f"unknown BVH builder '{builder}'; valid: {', '.join(BUILDERS)}")
        self.builder = builder
        self.block = tuple(block)
        self.count = count

    # ---------------------------------------------------------------- kernels

    def _fn(self, name: str, counters: bool = False):
        return load_module("fast.cu", variant_options(self.variant, counters)).get_function(name)

    def _util(self, name: str):
        return load_module("fast.cu").get_function(name)

    def _block(self):
        try:
            bx, by = (int(v) for v in self.block)
        except (TypeError, ValueError):
            raise RtbenchError(f"block must be two whole numbers (bx, by), got {self.block!r}") from None
        if bx <= 0 or by <= 0 or bx * by > 1024:
            raise RtbenchError(f"block {bx}x{by}: each side must be positive and bx*by <= 1024")
        if self.variant["mode"] == "persistent" and (bx * by) % 32:
            raise RtbenchError(f"block {bx}x{by}: persistent threads need a multiple of 32 threads")
        return bx, by

    def describe(self):
        info = device_info()
        info["block"] = "x".join(str(b) for b in self.block)
        info["variant"] = self.variant_name
        info["builder"] = self.builder or "binned"
        return info

    def kernel_attributes(self) -> dict:
        """Registers and local memory of the frame and trace kernels as loaded (NVRTC)."""
        out = {}
        names = {"mega": ("render_mega",), "split": ("primary_spawn", "shadow_shade"),
                 "persistent": ("render_persistent",)}[self.variant["mode"]] + ("trace_rays",)
        for c in (False, True):
            for k in names:
                f = self._fn(k, c)
                out[k + (" (COUNTERS)" if c else "")] = {"registers": int(f.num_regs),
                                                         "local_bytes": int(f.local_size_bytes)}
        return out

    # ---------------------------------------------------------------- prepare

    def prepare(self, scene, bvh=None, builder="binned"):
        import cupy

        try:
            return self._prepare(scene, bvh, builder)
        except cupy.cuda.memory.OutOfMemoryError:  # cupy's own temporaries (sort, cumsum, ...)
            free, total = cupy.cuda.runtime.memGetInfo()
            raise RtbenchError(f"GPU out of memory preparing {scene.name} ({scene.n_triangles} triangles): "
                               f"{free / 2**20:.1f} MiB free of {total / 2**20:.1f} MiB") from None

    def _prepare(self, scene, bvh, builder):
        import cupy

        builder = self.builder or builder
        if builder not in BUILDERS:
            raise RtbenchError(f"unknown BVH builder '{builder}'; valid: {', '.join(BUILDERS)}")
        from .memory import check_fits, fast_bytes  # issue 18: refuse before anything is allocated

        check_fits(f"{scene.name} ({scene.n_triangles:,} triangles)", fast_bytes(scene.n_triangles, builder, bvh))
        for c in (False, True):  # compile now, not inside a timed frame
            self._fn("trace_rays", c)
        _gate(0)  # compile util.cu now, not inside a timed frame
        cupy.cuda.Device().synchronize()
        data = {"n_tris": scene.n_triangles}
        if bvh is None and builder.startswith("lbvh"):
            from . import lbvh

            t0 = time.perf_counter()
            tri3 = to_device(scene.triangles, f"the triangles of {scene.name}")
            cupy.cuda.Device().synchronize()
            up_tri = (time.perf_counter() - t0) * 1e3
            out = lbvh.build_device(tri3, treelet=builder == "lbvh-treelet")
            build_ms = out["build_ms"]
            nodes32, order = out["nodes"], out["tri_order"]
            stats = lbvh.stats(out)
            extra_up = up_tri
            t0 = time.perf_counter()
        else:
            if bvh is None:
                bvh = bvhmod.build(scene, builder)
            build_ms = bvh.build_s * 1e3
            stats = bvh.stats
            cupy.cuda.Device().synchronize()
            t0 = time.perf_counter()
            tri3 = to_device(scene.triangles, f"the triangles of {scene.name}")
            nodes32 = to_device(bvh.nodes.view(F32).reshape(-1, 8), f"the BVH of {scene.name}")
            order = to_device(np.ascontiguousarray(bvh.tri_order, I32), "the leaf order")
            extra_up = 0.0
        data.update(tri3=tri3, order=order, nodes32=nodes32, n_nodes=int(nodes32.shape[0]))
        data["nodes64"] = self._node64(nodes32)
        data["tris"] = {}
        self._tris(data, bool(self.variant["WATERTIGHT"]))
        cupy.cuda.Device().synchronize()
        upload_ms = (time.perf_counter() - t0) * 1e3 + extra_up
        return Prepared(scene, data, {"build_ms": build_ms, "upload_ms": upload_ms}, stats)

    def _node64(self, nodes32):
        """NODE64 on the device, as rtbench.core.bvh.flatten.to_node64 computes it on the host."""
        import cupy

        n = int(nodes32.shape[0])
        inner = (nodes32.view(cupy.int32)[:, 7] == 0).astype(cupy.int32)
        k = int(inner.sum())
        if k == 0:  # the root is a leaf: one node, built on the host
            host = nodes32.get().view(bvhmod.BVH_NODE).reshape(-1)
            return to_device(to_node64(host).view(F32).reshape(-1, 16), "the 64-byte BVH")
        remap = cupy.cumsum(inner, dtype=cupy.int32) - 1
        out = alloc((k, 16), F32, "the 64-byte BVH")
        self._util("to_node64")(((n + 255) // 256,), (256,), (nodes32, remap, I32(n), out))
        return out

    def _tris(self, data, watertight: bool):
        """Leaf-ordered triangles (TRI_MT, or v0 v1 v2 for the watertight test), leaf ends flagged."""
        if watertight not in data["tris"]:
            n = data["n_tris"]
            t = alloc((n, 12), F32, "the leaf-ordered triangles")
            g = ((n + 255) // 256,)
            self._util("make_tris")(g, (256,), (data["tri3"], data["order"], I32(n), I32(int(watertight)), t))
            m = data["n_nodes"]
            self._util("mark_leaf_ends")(((m + 255) // 256,), (256,), (data["nodes32"], I32(m), t))
            data["tris"][watertight] = t
        return data["tris"][watertight]

    def _scene_args(self, prep):
        d = prep.data
        if self.variant["NODE32"]:
            nodes = d["nodes32"]
        elif self.variant["WIDE"]:
            width = 8 if self.variant["WIDE"] == 8 else 4
            key = f"nodes{width}"
            if key not in d:  # built on first use, on the host (the binary BVH comes back)
                host = d["nodes32"].get().view(bvhmod.BVH_NODE).reshape(-1)
                d[key] = to_device(to_wide(host, width).view(F32).reshape(-1, 7 * width), f"the {width}-wide BVH")
            nodes = d[key]
        else:
            nodes = d["nodes64"]
        return nodes, self._tris(d, bool(self.variant["WATERTIGHT"]))

    # ---------------------------------------------------------------- frames

    @staticmethod
    def params(prep, camera) -> np.ndarray:
        """struct FrameParams of fast.cu: the camera's 20 floats, eps, albedo, ambient, background."""
        s = prep.scene
        return np.concatenate([camera.params(), [s.ray_epsilon], s.color, [AMBIENT], BACKGROUND]).astype(F32)

    def gate(self, cycles: int = GATE_CYCLES):
        _gate(cycles)

    def frame_buffers(self, prep, camera, width, height, rows=None) -> dict:
        """Device buffers for one frame; launch_frame can then be called repeatedly (benchmarks)."""
        import cupy

        width, height = check_resolution(width, height)
        y0, y1 = row_range(rows, height)
        n = (y1 - y0) * width
        b = {"width": width, "height": height, "y0": y0, "rows": y1 - y0,
             "params": to_device(self.params(prep, camera), "frame parameters"),
             "img": alloc((y1 - y0, width, 3), np.uint8, f"a {width}x{y1 - y0} image"),
             "ctr": cupy.zeros(4, cupy.uint32)}
        if self.variant["mode"] == "split":
            b["q_o"] = alloc((n, 4), F32, "the shadow-ray queue")
            b["q_d"] = alloc((n, 4), F32, "the shadow-ray queue")
            b["q_pix"] = alloc(n, I32, "the shadow-ray queue")
        return b

    def _grid_2d(self, b):
        bx, by = self._block()
        return (-(-b["width"] // bx), -(-b["rows"] // by), 1), (bx, by, 1)

    def _sms(self) -> int:
        import cupy

        if not hasattr(self, "_n_sms"):
            self._n_sms = cupy.cuda.runtime.getDeviceProperties(cupy.cuda.Device().id)["multiProcessorCount"]
        return self._n_sms

    def _persistent_grid(self, fn):
        bx, by = self._block()
        threads = bx * by
        sms = self._sms()
        regs = max(int(fn.num_regs), 1)
        warps = min(64, 65536 // (((regs + 7) // 8) * 8 * 32))  # warps per SM the registers allow
        blocks = max(1, warps * 32 // threads)
        return (sms * blocks, 1, 1), (threads, 1, 1)

    def launch_frame(self, prep, b, counters: bool = False, heat=None, reset: bool = True):
        """Queue one frame's kernels, after resetting its counters (the split kernels' queue
        length and the persistent threads' tile counter live there); nothing is synchronised."""
        if reset:
            b["ctr"].fill(0)
        nodes, tris = self._scene_args(prep)
        common = (nodes, tris, b["params"], I32(b["width"]), I32(b["height"]), I32(b["y0"]), I32(b["rows"]),
                  b["img"], b["ctr"])
        mode = self.variant["mode"]
        if counters or mode == "mega":
            grid, block = self._grid_2d(b)
            h = heat if heat is not None else b["ctr"]
            self._fn("render_mega", counters)(grid, block, common + (h,))
        elif mode == "persistent":
            fn = self._fn("render_persistent")
            grid, block = self._persistent_grid(fn)
            fn(grid, block, common + (b["ctr"],))
        else:
            grid, block = self._grid_2d(b)
            self._fn("primary_spawn")(grid, block, common + (b["q_o"], b["q_d"], b["q_pix"]))
            self._fn("shadow_shade")((self._sms() * 16, 1, 1), (128, 1, 1),
                                     (nodes, tris, b["params"], b["ctr"], b["q_o"], b["q_d"], b["q_pix"], b["img"]))

    def launch_primary(self, prep, b, out_t, out_tri):
        """Queue the primary-rays-only kernel over the frame's pixels (closest t, triangle id)."""
        nodes, tris = self._scene_args(prep)
        grid, block = self._grid_2d(b)
        self._fn("primary_only")(grid, block, (nodes, tris, b["params"], I32(b["width"]), I32(b["height"]),
                                               I32(b["y0"]), I32(b["rows"]), out_t, out_tri))

    def render_refined(self, prep, camera, width, height, step: int = 4, tol: int = 12,
                       compact: bool | None = None) -> dict:
        """Coarse to fine on the GPU (fast.cu refine_coarse, then refine_fine; compact: the pixels
        left to trace queued by refine_mark and traced densely by refine_trace), as
        rtbench.core.refine.render_refined does on the host: {'image', 'primary_rays', 'shadow_rays',
        'frame_ms' (every pass, CUDA events behind the gate), 'wall_ms'}."""
        import cupy

        t0 = time.perf_counter()
        width, height = check_resolution(width, height)
        # (a frame one pixel wide or high is refined at step 1: its image is the full frame's, but
        # refine_fine, which needs two grid columns and rows, traces it a second time)
        step = check_step(width, height, step)
        compact = REFINE_COMPACT if compact is None else bool(compact)
        gw, gh = (width - 2 + step) // step + 1, (height - 2 + step) // step + 1
        b = self.frame_buffers(prep, camera, width, height)
        grid_rgb = alloc((gh * gw, 3), np.uint8, "the coarse grid")
        grid_cls = alloc(gh * gw, np.uint8, "the coarse grid")
        queue = alloc(width * height if compact else 1, I32, "the refinement queue")
        nodes, tris = self._scene_args(prep)
        head = (nodes, tris, b["params"], I32(width), I32(height), I32(step), I32(gw), I32(gh))
        grid, block = self._grid_2d(b)
        # kernels looked up (compiled at first use) and sizes read before the timed launches
        coarse = self._fn("refine_coarse")
        second = self._fn("refine_mark" if compact else "refine_fine")
        dense, waves = (self._fn("refine_trace"), self._sms() * 16) if compact else (None, 0)
        b["ctr"].fill(0)

        def launch():
            coarse((-(-gw * gh // TRACE_BLOCK), 1, 1), (TRACE_BLOCK, 1, 1), head + (grid_rgb, grid_cls, b["ctr"]))
            if not compact:
                second(grid, block, head + (I32(tol), grid_rgb, grid_cls, b["img"], b["ctr"]))
                return
            second(grid, block, head[3:] + (I32(tol), grid_rgb, grid_cls, b["img"], b["ctr"], queue))
            # one wave of blocks on every SM, grid-stride over the queue
            dense((waves, 1, 1), (TRACE_BLOCK, 1, 1),
                  (nodes, tris, b["params"], I32(width), I32(height), queue, b["img"], b["ctr"]))

        ms = timed(launch)
        ctr = b["ctr"].get()
        image = cupy.asnumpy(b["img"])
        return {"image": image, "primary_rays": int(ctr[0]), "shadow_rays": int(ctr[1]), "frame_ms": ms,
                "wall_ms": (time.perf_counter() - t0) * 1e3, "compact": compact}

    def frame_gpu(self, prep, camera, width, height, rows=None):
        """One timed frame left on the GPU: (buffers, frame ms from CUDA events)."""
        b = self.frame_buffers(prep, camera, width, height, rows)
        self._scene_args(prep)
        b["ctr"].fill(0)
        return b, timed(lambda: self.launch_frame(prep, b, reset=False))

    def render_view(self, prep, camera, width, height):
        """The frame left on the GPU for the live view: (device RGB image, GPU ms)."""
        b, frame_ms = self.frame_gpu(prep, camera, width, height)
        return b["img"], frame_ms

    def render(self, prep, camera, width, height, rows=None):
        t0 = time.perf_counter()
        b, frame_ms = self.frame_gpu(prep, camera, width, height, rows)
        t1 = time.perf_counter()
        img = b["img"].get()
        ctr = b["ctr"].get()
        t2 = time.perf_counter()
        hits, shadow = int(ctr[0]), int(ctr[1])
        timings = {"frame_ms": frame_ms, "download_ms": (t2 - t1) * 1e3, "end_to_end_ms": (t2 - t0) * 1e3}
        counters = {"hits": hits, "shadow_rays": shadow}
        heat = None
        if self.count:
            heat, nv, nt = self._count_frame(prep, b)
            counters.update(nodes_visited=nv, tris_tested=nt)
        return Frame(img, rays=img.shape[0] * img.shape[1] + shadow, timings=timings, counters=counters, heat=heat)

    def _count_frame(self, prep, b):
        """The -DCOUNTERS megakernel of the same frame (same traversal): per-pixel counts."""
        heat = alloc((b["rows"], b["width"], 2), I32, "the counters")
        img = b["img"]
        b = dict(b, img=alloc(img.shape, np.uint8, "an image"))
        self.launch_frame(prep, b, counters=True, heat=heat)
        sums = heat.sum(axis=(0, 1), dtype=np.int64).get()
        return (heat[:, :, 0] + heat[:, :, 1]).get(), int(sums[0]), int(sums[1])

    # ---------------------------------------------------------------- rays

    def trace_buffers(self, n: int, counters: bool = False) -> tuple:
        out = (alloc(n, F32, "hit distances"), alloc(n, I32, "hit triangles"), alloc(n, F32, "hit u"),
               alloc(n, F32, "hit v"))
        if counters:
            return out + (alloc(n, I32, "node counters"), alloc(n, I32, "triangle counters"))
        return out + (out[1], out[1])  # unused by the plain build

    def launch_trace(self, prep, rays, out, any_hit: bool, counters: bool = False):
        o, d, tm = rays
        n = o.shape[0]
        nodes, tris = self._scene_args(prep)
        self._fn("trace_rays", counters)((-(-n // TRACE_BLOCK), 1, 1), (TRACE_BLOCK, 1, 1),
                                         (nodes, tris, o, d, tm, I32(n), I32(int(any_hit)), *out))

    def _trace(self, prep, origins, dirs, tmax, any_hit):
        rays = upload_rays(origins, dirs, tmax)
        n = rays[0].shape[0]
        out = self.trace_buffers(n)
        self._scene_args(prep)
        ms = timed(lambda: self.launch_trace(prep, rays, out, any_hit))
        nv = nt = None
        if self.count and not any_hit:
            cnt = self.trace_buffers(n, counters=True)
            self.launch_trace(prep, rays, cnt, any_hit, counters=True)
            nv, nt = cnt[4].get(), cnt[5].get()
        return out, nv, nt, ms

    def trace(self, prep, origins, dirs, tmax=None):
        if len(origins) == 0:
            e = np.empty(0, F32)
            return Hits(e, np.empty(0, I32), e, e, np.empty(0, I32), np.empty(0, I32), 0.0)
        (t, tri, u, v, _, _), nv, nt, ms = self._trace(prep, origins, dirs, tmax, False)
        return Hits(t.get(), tri.get(), u.get(), v.get(), nv, nt, trace_ms=ms)

    def occluded(self, prep, origins, dirs, tmax):
        if len(origins) == 0:
            return np.empty(0, bool)
        (_, tri, _, _, _, _), _, _, self.last_occluded_ms = self._trace(prep, origins, dirs, tmax, True)
        return tri.get() >= 0

    # ---------------------------------------------------------------- effects (issue 17)

    def trace_device(self, prep, o, d, tmax, any_hit: bool, timed_: bool = True):
        """Rays already on the device (cupy (N, 3) origins and directions, (N,) tmax): (t, tri,
        GPU ms of the launch, or 0 untimed), t and tri left on the device."""
        out = self.trace_buffers(len(o))
        self._scene_args(prep)
        launch = lambda: self.launch_trace(prep, (o, d, tmax), out, any_hit)  # noqa: E731
        ms = timed(launch, EFFECTS_GATE_CYCLES) if timed_ else (launch() or 0.0)
        return out[0], out[1], ms

    def render_effects(self, prep, camera, width, height, settings, record=False, rows=None, timed_: bool = False):
        """rtbench.core.effects' frame with every bounce on the device (tracers/cuda/effects.py)."""
        from .effects import render_on_device

        return render_on_device(self, prep, camera, width, height, settings, record, rows, timed_)



__all__ = ["FastBackend", "VARIANTS", "DEFAULT", "NODE4", "NODE8", "NODE64", "to_wide", "unavailable"]
