"""`cuda`: the fast GPU backend (fast.cu), and its GPU BVH builder (lbvh).

Same rays (make_ray), same traversal semantics and the same shading as tracers/numba_cpu.py;
what differs is how: a 4-wide BVH (rtbench.core.bvh.layout.NODE4, 112 bytes) read as float4
through __ldg, children visited nearest first, leaf-ordered triangles (TRI_VERTS) with a
last-in-leaf flag, the watertight triangle test, any-hit shadow rays walked from the light, one
megakernel per frame in 8x16 blocks. That is the one kernel left of the variants measured
(``DEFAULT`` names it, as benchmarks/bench_fast.py's results do); the others and their numbers are
in docs/fast-kernel-notes.md and git history.

Builders: "binned" / "thesis" (CPU, rtbench.core.bvh) or "lbvh" / "lbvh-treelet" (on the GPU,
tracers/cuda/lbvh.py), from ``FastBackend(builder=...)`` or ``prepare(..., builder=...)``.

Timings: Prepared.timings build_ms (CPU builder, or the GPU LBVH), upload_ms (upload, the 4-wide
layout made from the binary BVH, the triangles put in leaf order on the device), prepare_ms (the
whole prepare, wall clock); for the GPU LBVH also triangles_upload_ms, treelet_ms (GPU time of the
treelet passes; treelet_rounds_ms, each round's) and collapse_ms (GPU time of the 4-wide collapse, node4_device: the
LBVH's tree never comes to the host; its statistics are computed on the device when first read, after the first frame). Frame.timings frame_ms (CUDA events around the frame's kernels,
launched behind a short GPU-side gate so Python's launch gaps are not timed), download_ms,
end_to_end_ms. Counters hits and shadow_rays come from the timed frame (one atomic per warp);
nodes_visited and tris_tested from a separately compiled -DCOUNTERS build, run after the timed
one when ``count`` is on (nodes_visited counts node fetches: one 112-byte node tests four boxes).
"""

from __future__ import annotations

import time

import numpy as np

from rtbench.core import bvh as bvhmod
from rtbench.core.bvh.flatten import to_node4
from rtbench.core.camera import AMBIENT, BACKGROUND, check_resolution
from rtbench.core.errors import RtbenchError
from rtbench.core.refine import check_step

from ..base import Backend, Frame, Hits, LazyStats, Prepared
from . import GATE_CYCLES, alloc, block_shape, device_info, load_module, row_range, timed, to_device, upload_rays
from . import gate as _gate
from . import unavailable as _unavailable

F32 = np.float32
I32 = np.int32
TRACE_BLOCK = 128
BUILDERS = ("binned", "thesis", "lbvh", "lbvh-treelet")

# The kernel (fast.cu) by the name its measurements carry (results/fast-kernel/bench-*.json):
# 4-wide BVH without stacked entry distances, the watertight test (Embree's hit counts exactly),
# shadow segments walked from the light, 8x16 blocks. docs/fast-kernel-notes.md has every variant
# measured on the way there and why it was dropped.
DEFAULT = "wide4-watertight-nostackt-fromlight"
DEFAULT_BLOCK = (8, 16)
# Coarse to fine: the refined pixels traced in place (refine_fine: measured on the GPU,
# results/gpu-refine, x0.60-1.08 of a full frame) or compacted into a queue and traced densely
# (refine_mark + refine_trace: checked on the CPU, not yet run on a GPU; make it the default once
# bench_fast.py --sections refine says it is faster).
REFINE_COMPACT = False
# The gate before an effects trace launch timed on its own: the launch's host work, no more.
EFFECTS_GATE_CYCLES = 20_000
# How render_effects runs a frame: "wavefront" (tracers/cuda/effects.py: every bounce's rays a
# batch through trace_rays, cupy between) or "mega" (tracers/cuda/effects_mega.py: one thread per
# pixel through its whole path tree, one launch). The megakernel is the default: x9.7-68.5 the
# wavefront on the same rays and images (results/gpu-effects-mega); the wavefront stays for the
# recorded and per-type timed frames, which the megakernel cannot give.
EFFECTS_MODES = ("wavefront", "mega")
DEFAULT_EFFECTS_MODE = "mega"


# The kernels by the file of their job: fast.cu frames and rays, refine.cu coarse to fine,
# upload.cu prepare's layout work (the traversal of all of them: traverse.cuh).
KERNEL_FILES = {k: "refine.cu" for k in ("refine_coarse", "refine_fine", "refine_mark", "refine_trace")}


def unavailable() -> str | None:
    return _unavailable()


def kernel_options(counters: bool = False) -> tuple:
    """NVRTC options of fast.cu (and refine.cu): the counting twin."""
    return ("-DCOUNTERS=1",) if counters else ()


def _indexed(scene) -> bool:
    v, f, n = scene.vertices, scene.faces, scene.n_triangles
    return (v.dtype == np.float32 and f.dtype == np.int32 and v.ndim == 2 and v.shape[1:] == (3,)
            and f.shape == (n, 3) and v.nbytes + f.nbytes < 36 * n)


def triangles_upload_bytes(scene) -> int:
    """The bytes upload_triangles sends for a scene (its triangles_upload_ms covers them)."""
    return int(scene.vertices.nbytes + scene.faces.nbytes) if _indexed(scene) else 36 * int(scene.n_triangles)


def upload_triangles(scene):
    """scene.triangles on the device, bit for bit: the (F, 3, 3) float32 corners gathered there from
    the indexed mesh (vertices by faces) where that is fewer bytes to send (a grid of a model: half),
    else the corners sent as they are (a soup, whose vertices are not shared). Big arrays go up
    through to_device's pinned staging buffers."""
    import cupy

    v, f, n = scene.vertices, scene.faces, scene.n_triangles
    if not _indexed(scene):
        return to_device(scene.triangles, f"the triangles of {scene.name}")
    vd = to_device(np.ascontiguousarray(v), f"the vertices of {scene.name}")
    fd = to_device(np.ascontiguousarray(f), f"the faces of {scene.name}")
    tri3 = alloc((n, 3, 3), F32, f"the triangles of {scene.name}")
    cupy.take(vd, fd, axis=0, out=tri3)  # the validated scene's indices are all in range
    return tri3


def node4_device(nodes32, level_sizes):
    """rtbench.core.bvh.flatten.to_node4 on the device (upload.cu: node4_mark, a prefix sum,
    node4_emit): the NODE4 records, byte for byte to_node4's, of a binary BVH on the device in
    level order (nodes32: cupy (M, 8) float32, the BVH_NODE bytes; level_sizes: nodes per depth,
    the LBVH's). Returns cupy (W, 28) float32. One host sync: the number of 4-wide nodes."""
    import cupy

    m = int(nodes32.shape[0])
    sizes = np.asarray(level_sizes, np.int64)
    if sizes.sum() != m or m == 0:
        raise RtbenchError(f"the BVH's {m} nodes are not its levels' {int(sizes.sum())}")
    starts = cupy.asarray(np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(I32))
    mod = load_module("upload.cu")
    grid = (-(-m // 256),)
    wide = alloc(m, I32, "the 4-wide collapse")
    mod.get_function("node4_mark")(grid, (256,), (nodes32, I32(m), starts, I32(len(sizes)), wide))
    widx = cupy.cumsum(wide, dtype=cupy.int32)
    w = int(widx[-1])
    widx -= wide  # exclusive: the Node4 of each flagged node, in node order as to_node4 numbers them
    out = alloc((w, 28), F32, "the 4-wide BVH")
    mod.get_function("node4_emit")(grid, (256,), (nodes32, I32(m), wide, widx, out))
    return out


class FastBackend(Backend):
    name = "cuda"
    kind = "gpu"
    effects_device = True  # render_effects(): every bounce on the GPU (tracers/cuda/effects.py)
    device_trace = True  # trace_device: its trace kernel on cupy arrays
    effects_modes = EFFECTS_MODES  # FastBackend(effects_mode=...): the wavefront or the megakernel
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
    warm_when_made = True  # the first prepare of a run is a scene's, not NVRTC's (warm_up)
    warm_up_ms: float | None = None  # warm_up's wall time, once it ran (describe())
    # From rtbench.core.bvh.layout's NODE4 and TRI_VERTS and fast.cu's loads (no measurement).
    memory_note = ("the fast layout reads one 112-B 4-wide node (the four children's boxes and links, all "
                   "used) per inner node visited and a 48-B triangle of three float4 (v0, v1, v2; v0.w "
                   "holds the id and the last-in-leaf flag, 40 B used)")

    unavailable = staticmethod(unavailable)

    def __init__(self, builder: str | None = None, block=DEFAULT_BLOCK, count: bool = True,
                 effects_mode: str = DEFAULT_EFFECTS_MODE):
        if builder is not None and builder not in BUILDERS:
            raise RtbenchError(f"unknown BVH builder '{builder}'; valid: {', '.join(BUILDERS)}")
        if effects_mode not in EFFECTS_MODES:
            raise RtbenchError(f"unknown effects mode '{effects_mode}'; valid: {', '.join(EFFECTS_MODES)}")
        self.effects_mode = effects_mode
        self.builder = builder
        self.block = tuple(block)
        self.count = count

    def warm_up(self) -> None:
        """The one-time costs of the process when the registry makes the backend (warm_when_made),
        not in the first scene's prepare: NVRTC's compile of every module (cupy's disk cache after
        the first run), the LBVH builds' first kernels (cupy's sort and scans), the pinned staging
        buffers of big uploads, the first frame's allocations. The warm-up frame goes through
        both GPU builders (no host build, no numba), as plane:8, a mesh that goes up indexed (cupy's
        gather of the corners runs: a compile on a machine's first run that would otherwise land in
        the first scene's upload). ``warm_up_ms``: its wall time (describe())."""
        import cupy

        from rtbench.core import compiling
        from rtbench.core.scenes import plane

        from . import staging

        if self.warm_up_ms is not None:  # once an instance (the view warms what the registry made)
            return
        t0 = time.perf_counter()
        with compiling.section(announce_after=1.0, what="cuda"):
            for builder in self.device_builders:
                self._warm_up_frame(plane(8), builder=builder)
        staging(cupy.cuda.Device().id)
        self.warm_up_ms = (time.perf_counter() - t0) * 1e3

    # ---------------------------------------------------------------- kernels

    def _fn(self, name: str, counters: bool = False):
        return load_module(KERNEL_FILES.get(name, "fast.cu"), kernel_options(counters)).get_function(name)

    def _util(self, name: str):
        return load_module("upload.cu").get_function(name)

    def _block(self):
        return block_shape(self.block)

    def describe(self):
        info = device_info()
        info["block"] = "x".join(str(b) for b in self.block)
        info["variant"] = DEFAULT
        info["builder"] = self.builder or "binned"
        info["effects_mode"] = getattr(self, "effects_mode", DEFAULT_EFFECTS_MODE)
        if self.warm_up_ms is not None:  # the backend's start-up, once a process
            info["warm_up_ms"] = round(self.warm_up_ms, 1)
        return info

    def kernel_attributes(self) -> dict:
        """Registers and local memory of the frame and trace kernels as loaded (NVRTC)."""
        out = {}
        for c in (False, True):
            for k in ("render_mega", "trace_rays"):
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

        t_start = time.perf_counter()
        builder = self.builder or builder
        if builder not in BUILDERS:
            raise RtbenchError(f"unknown BVH builder '{builder}'; valid: {', '.join(BUILDERS)}")
        from .memory import check_fits, fast_bytes  # issue 18: refuse before anything is allocated

        check_fits(f"{scene.name} ({scene.n_triangles:,} triangles)", fast_bytes(scene.n_triangles, builder, bvh))
        for c in (False, True):  # compile now, not inside a timed frame (cupy caches them on disk)
            self._fn("trace_rays", c)
        self._fn("render_mega")
        load_module("upload.cu")
        _gate(0)  # compile util.cu now, not inside a timed frame
        cupy.cuda.Device().synchronize()
        data = {"n_tris": scene.n_triangles}
        timings = {}
        if bvh is None and builder.startswith("lbvh"):
            from . import lbvh

            t0 = time.perf_counter()
            tri3 = upload_triangles(scene)
            cupy.cuda.Device().synchronize()
            up_tri = (time.perf_counter() - t0) * 1e3
            out = lbvh.build_device(tri3, treelet=builder == "lbvh-treelet")
            build_ms = out["build_ms"]
            nodes32, order = out["nodes"], out["tri_order"]
            # on the device when first asked for (the tree never comes to the host), after the
            # first frame: the statistics are for the tables, not for tracing
            tree = {"nodes": nodes32, "level_sizes": out["level_sizes"]}
            stats = LazyStats(lambda: lbvh.stats(tree))
            timings.update(triangles_upload_ms=up_tri)
            if builder == "lbvh-treelet":
                timings["treelet_ms"] = float(out["phase_ms"]["treelet"])
                # GPU ms of each round (lbvh.TREELET_GAMMAS): where the pass's time goes
                timings["treelet_rounds_ms"] = [float(v) for v in out["treelet_rounds_ms"]]
            # the LBVH's level order gives every node's depth: the 4-wide collapse runs on the device
            data["level_sizes"] = list(out["level_sizes"])
            data["build_phase_ms"] = dict(out["phase_ms"])  # GPU ms of each build step (CUDA events)
            extra_up = up_tri
            t0 = time.perf_counter()
        else:
            if bvh is None:
                bvh = bvhmod.build(scene, builder)
            build_ms = bvh.build_s * 1e3
            stats = bvh.stats
            cupy.cuda.Device().synchronize()
            t0 = time.perf_counter()
            tri3 = upload_triangles(scene)
            nodes32 = to_device(bvh.nodes.view(F32).reshape(-1, 8), f"the BVH of {scene.name}")
            order = to_device(np.ascontiguousarray(bvh.tri_order, I32), "the leaf order")
            # a host BVH (depth-first order) is collapsed where it is, then uploaded
            data["nodes4"] = to_device(to_node4(bvh.nodes).view(F32).reshape(-1, 28), "the 4-wide BVH")
            extra_up = 0.0
        data.update(tri3=tri3, order=order, nodes32=nodes32, n_nodes=int(nodes32.shape[0]))
        self._tris(data)
        ev = (cupy.cuda.Event(), cupy.cuda.Event())
        ev[0].record()
        self._nodes4(data)
        ev[1].record()
        cupy.cuda.Device().synchronize()
        upload_ms = (time.perf_counter() - t0) * 1e3 + extra_up
        if "level_sizes" in data:
            timings["collapse_ms"] = float(cupy.cuda.get_elapsed_time(*ev))
        timings.update(build_ms=build_ms, upload_ms=upload_ms, prepare_ms=(time.perf_counter() - t_start) * 1e3)
        return Prepared(scene, data, timings, stats)

    def _tris(self, data):
        """Leaf-ordered TRI_VERTS triangles (v0 v1 v2, v0.w the id), the last of each leaf flagged."""
        if "tris" not in data:
            n = data["n_tris"]
            t = alloc((n, 12), F32, "the leaf-ordered triangles")
            self._util("make_tris")(((n + 255) // 256,), (256,), (data["tri3"], data["order"], I32(n), t))
            m = data["n_nodes"]
            self._util("mark_leaf_ends")(((m + 255) // 256,), (256,), (data["nodes32"], I32(m), t))
            data["tris"] = t
        return data["tris"]

    def _nodes4(self, data):
        """NODE4 of the binary BVH: a host BVH's made by to_node4 in prepare; the GPU LBVH's made
        on the device (node4_device), from its level order."""
        if "nodes4" not in data:
            data["nodes4"] = node4_device(data["nodes32"], data["level_sizes"])
        return data["nodes4"]

    def _scene_args(self, prep):
        return self._nodes4(prep.data), self._tris(prep.data)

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
        b = {"width": width, "height": height, "y0": y0, "rows": y1 - y0,
             "params": to_device(self.params(prep, camera), "frame parameters"),
             "img": alloc((y1 - y0, width, 3), np.uint8, f"a {width}x{y1 - y0} image"),
             "ctr": cupy.zeros(4, cupy.uint32)}
        return b

    def _grid_2d(self, b):
        bx, by = self._block()
        return (-(-b["width"] // bx), -(-b["rows"] // by), 1), (bx, by, 1)

    def _sms(self) -> int:
        import cupy

        if not hasattr(self, "_n_sms"):
            self._n_sms = cupy.cuda.runtime.getDeviceProperties(cupy.cuda.Device().id)["multiProcessorCount"]
        return self._n_sms

    def launch_frame(self, prep, b, counters: bool = False, heat=None, reset: bool = True):
        """Queue one frame's megakernel, after resetting its counters; nothing is synchronised."""
        if reset:
            b["ctr"].fill(0)
        nodes, tris = self._scene_args(prep)
        grid, block = self._grid_2d(b)
        self._fn("render_mega", counters)(grid, block, (nodes, tris, b["params"], I32(b["width"]), I32(b["height"]),
                                                        I32(b["y0"]), I32(b["rows"]), b["img"], b["ctr"],
                                                        heat if heat is not None else b["ctr"]))

    def launch_primary(self, prep, b, out_t, out_tri):
        """Queue the primary-rays-only kernel over the frame's pixels (closest t, triangle id)."""
        nodes, tris = self._scene_args(prep)
        grid, block = self._grid_2d(b)
        self._fn("primary_only")(grid, block, (nodes, tris, b["params"], I32(b["width"]), I32(b["height"]),
                                               I32(b["y0"]), I32(b["rows"]), out_t, out_tri))

    def render_refined(self, prep, camera, width, height, step: int = 4, tol: int = 12,
                       compact: bool | None = None) -> dict:
        """Coarse to fine on the GPU (refine.cu: refine_coarse, then refine_fine; compact: the pixels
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
        """rtbench.core.effects' frame with every bounce on the device: the megakernel
        (tracers/cuda/effects_mega.py) in effects mode "mega", unless the rays are to be recorded
        or timed by type (it has neither); else the wavefront (tracers/cuda/effects.py)."""
        if getattr(self, "effects_mode", DEFAULT_EFFECTS_MODE) == "mega" and not record and not timed_:
            from .effects_mega import render_mega

            return render_mega(self, prep, camera, width, height, settings, rows)
        from .effects import render_on_device

        return render_on_device(self, prep, camera, width, height, settings, record, rows, timed_)


__all__ = ["FastBackend", "DEFAULT", "unavailable"]
