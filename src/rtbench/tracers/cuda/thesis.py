"""`cuda-thesis`: the thesis's ray tracer (chapter 4) on the GPU, through cupy.

One kernel per frame in 2D blocks (16x16 as the thesis; ``block`` is settable for the block-size
experiment), one thread per pixel, rays made on the GPU from the CPU's camera parameters, the BVH
in the thesis's three arrays (bounds, info, triangle index list), the image written to a GPU
buffer (see :meth:`ThesisBackend.frame_gpu`) that leaves the GPU only when rendered to a Frame.

Timings: ``Prepared.timings`` = build_ms (CPU BVH), upload_ms; ``Frame.timings`` = frame_ms (the
frame kernel, CUDA events, queued behind a GPU-side gate so the host's launch work is not
timed), download_ms, end_to_end_ms (camera upload + kernel + download, wall
clock), count_ms (the counting launch, outside the others). Counters: hits and shadow rays come
from the timed frame itself (flag bits in the image's alpha byte); nodes visited and triangles
tested from a second launch of a build with -DCOUNTERS=1, so the timed kernel carries no counters.
With ``count`` on (the default) every render and trace makes that second launch, and Frame.heat
(per-pixel nodes + triangles) comes from it; ``count = False`` skips it (no heat, and counters
only hits and shadow_rays).
"""

from __future__ import annotations

import time

import numpy as np

from rtbench.core import bvh as bvhmod
from rtbench.core.bvh.flatten import to_thesis
from rtbench.core.camera import AMBIENT, BACKGROUND, check_resolution

from ..base import Backend, Frame, Hits, Prepared
from . import alloc, block_shape, device_info, gate, load_module, row_range, timed, to_device, upload_rays
from . import unavailable as _unavailable

F32 = np.float32
I32 = np.int32
TRACE_BLOCK = 256  # threads per block of the batched trace kernel (compare, not the frame)
KERNELS = ("render", "trace", "rays")


def unavailable() -> str | None:
    return _unavailable()


def host_arrays(scene, bvh) -> dict:
    """The kernels' scene arguments, in order, as host arrays: the thesis's three BVH arrays
    (bounds min/max/centre float4, info int4, triangle index list) and the scene as it kept it
    (float4-padded vertices, int4-padded faces)."""
    bounds, info = to_thesis(bvh.nodes)
    verts = np.zeros((len(scene.vertices), 4), F32)
    verts[:, :3] = scene.vertices
    faces = np.zeros((scene.n_triangles, 4), I32)
    faces[:, :3] = scene.faces
    return {
        "bounds": bounds.view(F32).reshape(-1, 12),
        "info": info.view(I32).reshape(-1, 4),
        "index": np.ascontiguousarray(bvh.tri_order, I32),
        "verts": verts,
        "faces": faces,
    }


def frame_scalars(scene) -> tuple:
    """The render kernel's scalar shading arguments after (width, height, y0, rows)."""
    return (F32(scene.ray_epsilon), *(F32(c) for c in scene.color), F32(AMBIENT), *(F32(c) for c in BACKGROUND))


class ThesisBackend(Backend):
    name = "cuda-thesis"
    kind = "gpu"
    effects_device = True  # render_effects(): every bounce on the GPU (tracers/cuda/effects.py)
    device_trace = True  # trace_device: its trace kernel on cupy arrays
    requires = ("cupy-cuda12x|cupy-cuda13x|cupy",)
    error_modules = ("cupy", "cupy_backends")
    counts = True
    counts_switch = True
    block_shape = True
    split_gpus = True
    split_rows = True
    timed_occlusion = True
    # From the structs in rtbench.core.bvh.layout and thesis.cu's loads (no measurement).
    memory_note = ("the thesis's layout reads an int4 node info (16 B, 12 used) per node visited, two "
                   "48-B float4-padded child boxes (36 B used each) per inner node, and per triangle "
                   "a 4-B index, an int4 face (12 B used) and three float4 vertices (36 B used): a quarter "
                   "of every 16-B load is padding")

    unavailable = staticmethod(unavailable)

    def __init__(self, block=(16, 16), count: bool = True):
        self.block = tuple(block)
        self.count = count

    def _kernel(self, name: str, counters: bool = False):
        return load_module("thesis.cu", ("-DCOUNTERS=1",) if counters else ()).get_function(name)

    def _block(self) -> tuple[int, int, int]:
        return block_shape(self.block) + (1,)

    def describe(self):
        info = device_info()
        info["block"] = "x".join(str(b) for b in self.block)
        return info

    def prepare(self, scene, bvh=None, builder="binned"):
        import cupy

        if bvh is None:
            bvh = bvhmod.build(scene, builder)
        host = host_arrays(scene, bvh)
        from .memory import check_fits  # issue 18: refuse before anything is uploaded

        check_fits(f"{scene.name} ({scene.n_triangles:,} triangles)", sum(int(v.nbytes) for v in host.values()))
        for c in (False, True):  # compile both builds now, not inside a timed frame
            for k in KERNELS:
                self._kernel(k, c)
        gate(0)  # util.cu compiled now too
        cupy.cuda.Device().synchronize()
        t0 = time.perf_counter()
        data = {k: to_device(v, f"the scene's {k} ({scene.name}, {scene.n_triangles} triangles)")
                for k, v in host.items()}
        cupy.cuda.Device().synchronize()
        upload_ms = (time.perf_counter() - t0) * 1e3
        data["n_nodes"] = len(bvh.nodes)
        return Prepared(scene, data, {"build_ms": bvh.build_s * 1e3, "upload_ms": upload_ms}, bvh.stats)

    @staticmethod
    def _scene_args(prep):
        d = prep.data
        return (d["bounds"], d["info"], d["index"], d["verts"], d["faces"])

    def _frame_args(self, prep, cam, width, height, y0, n_rows, out, heat=None):
        args = (*self._scene_args(prep), cam, I32(width), I32(height), I32(y0), I32(n_rows),
                *frame_scalars(prep.scene), out)
        return args + ((heat,) if heat is not None else ())

    def frame_gpu(self, prep, camera, width, height, rows=None):
        """Launch the frame kernel and leave the image on the GPU: returns (device uchar4 image
        (rows, width, 4), alpha = hit | shadow << 1), kernel ms from CUDA events)."""
        width, height = check_resolution(width, height)
        y0, y1 = row_range(rows, height)
        bx, by, _ = self._block()
        cam = to_device(camera.params(), "camera parameters")
        out = alloc((y1 - y0, width, 4), np.uint8, f"a {width}x{y1 - y0} image")
        grid = (-(-width // bx), -(-(y1 - y0) // by), 1)
        kernel, args = self._kernel("render"), self._frame_args(prep, cam, width, height, y0, y1 - y0, out)
        return out, timed(lambda: kernel(grid, (bx, by, 1), args))

    def render_view(self, prep, camera, width, height):
        """The frame left on the GPU for the live view: (device uchar4 image, kernel GPU ms)."""
        return self.frame_gpu(prep, camera, width, height)

    def render(self, prep, camera, width, height, rows=None):
        t0 = time.perf_counter()
        out, frame_ms = self.frame_gpu(prep, camera, width, height, rows)
        t1 = time.perf_counter()
        host = out.get()
        t2 = time.perf_counter()
        img = np.ascontiguousarray(host[:, :, :3])
        flags = host[:, :, 3]
        hits = int(np.count_nonzero(flags & 1))
        shadow = int(np.count_nonzero(flags & 2))
        timings = {"frame_ms": frame_ms, "download_ms": (t2 - t1) * 1e3, "end_to_end_ms": (t2 - t0) * 1e3}
        counters = {"hits": hits, "shadow_rays": shadow}
        heat = None
        if self.count:
            heat, nodes, tris, timings["count_ms"] = self._count_frame(prep, camera, width, height, rows)
            counters.update(nodes_visited=nodes, tris_tested=tris)
        return Frame(img, rays=img.shape[0] * img.shape[1] + shadow, timings=timings, counters=counters, heat=heat)

    def _count_frame(self, prep, camera, width, height, rows):
        """The -DCOUNTERS=1 build of the same frame: per-pixel (nodes, tris), summed on the GPU."""
        width, height = check_resolution(width, height)
        y0, y1 = row_range(rows, height)
        bx, by, _ = self._block()
        cam = to_device(camera.params(), "camera parameters")
        out = alloc((y1 - y0, width, 4), np.uint8, f"a {width}x{y1 - y0} image")
        heat = alloc((y1 - y0, width, 2), np.int32, "the counters")
        grid = (-(-width // bx), -(-(y1 - y0) // by), 1)
        kernel, args = self._kernel("render", True), self._frame_args(prep, cam, width, height, y0, y1 - y0, out, heat)
        ms = timed(lambda: kernel(grid, (bx, by, 1), args))
        sums = heat.sum(axis=(0, 1), dtype=np.int64).get()
        return (heat[:, :, 0] + heat[:, :, 1]).get(), int(sums[0]), int(sums[1]), ms

    def _launch_trace(self, prep, o, d, tm, any_hit, counters):
        n = o.shape[0]
        t = alloc(n, F32, "hit distances")
        tri = alloc(n, I32, "hit triangles")
        u = alloc(n, F32, "hit u")
        v = alloc(n, F32, "hit v")
        extra = (alloc(n, I32, "node counters"), alloc(n, I32, "triangle counters")) if counters else ()
        args = (*self._scene_args(prep), o, d, tm, I32(n), I32(1 if any_hit else 0), t, tri, u, v, *extra)
        kernel = self._kernel("trace", counters)
        ms = timed(lambda: kernel((-(-n // TRACE_BLOCK), 1, 1), (TRACE_BLOCK, 1, 1), args))
        return (t, tri, u, v, *extra), ms


    def trace(self, prep, origins, dirs, tmax=None):
        o, d, tm = upload_rays(origins, dirs, tmax)
        n = o.shape[0]
        if n == 0:
            e = np.empty(0, F32)
            return Hits(e, np.empty(0, I32), e, e, np.empty(0, I32), np.empty(0, I32), 0.0)
        (t, tri, u, v), ms = self._launch_trace(prep, o, d, tm, False, False)
        nv = nt = None
        if self.count:
            (_, _, _, _, cnv, cnt), _ = self._launch_trace(prep, o, d, tm, False, True)
            nv, nt = cnv.get(), cnt.get()
        return Hits(t.get(), tri.get(), u.get(), v.get(), nv, nt, trace_ms=ms)

    def occluded(self, prep, origins, dirs, tmax):
        o, d, tm = upload_rays(origins, dirs, tmax)
        if o.shape[0] == 0:
            return np.empty(0, bool)
        (_, tri, _, _), self.last_occluded_ms = self._launch_trace(prep, o, d, tm, True, False)
        return tri.get() >= 0

    def trace_device(self, prep, o, d, tmax, any_hit: bool, timed_: bool = True):
        """Rays already on the device (cupy arrays): (t, tri, GPU ms), left on the device (issue 17)."""
        (t, tri, _, _), ms = self._launch_trace(prep, o, d, tmax, any_hit, False)
        return t, tri, ms if timed_ else 0.0

    def render_effects(self, prep, camera, width, height, settings, record=False, rows=None, timed_: bool = False):
        """rtbench.core.effects' frame with every bounce on the device (tracers/cuda/effects.py)."""
        from .effects import render_on_device

        return render_on_device(self, prep, camera, width, height, settings, record, rows, timed_)

    def rays_gpu(self, camera, width, height, rows=None):
        """The primary rays exactly as the frame kernel makes them, as host (N,3) arrays (tests)."""
        width, height = check_resolution(width, height)
        y0, y1 = row_range(rows, height)
        bx, by, _ = self._block()
        n = (y1 - y0) * width
        cam = to_device(camera.params(), "camera parameters")
        o = alloc((n, 3), F32, "ray origins")
        d = alloc((n, 3), F32, "ray directions")
        grid = (-(-width // bx), -(-(y1 - y0) // by), 1)
        self._kernel("rays")(grid, (bx, by, 1), (cam, I32(width), I32(height), I32(y0), I32(y1 - y0), o, d))
        return o.get(), d.get()

    def kernel_attributes(self) -> dict:
        """Registers and local memory of the kernels as loaded (NVRTC build), both builds."""
        out = {}
        for c in (False, True):
            for k in KERNELS:
                f = self._kernel(k, c)
                out[k + (" (COUNTERS)" if c else "")] = {
                    "registers": int(f.num_regs), "local_bytes": int(f.local_size_bytes),
                    "max_threads_per_block": int(f.max_threads_per_block)}
        return out
