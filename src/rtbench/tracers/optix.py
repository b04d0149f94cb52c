"""OptiX through Mitsuba 3 as a measured peer (variant ``cuda_ad_rgb``).

The mesh is our vertices/faces as one ``mi.Mesh`` in a ``mi.load_dict`` scene (Mitsuba builds
the OptiX acceleration structure). Closest hits: ``scene.ray_intersect_preliminary`` (t,
prim_index, prim_uv: Moeller-Trumbore's u, v, the same convention as ours); shadows:
``scene.ray_test`` with maxt = distance to the light. The frame is rtbench/shading.py written
in Dr.Jit, so primary trace, shading, shadow trace and the packed RGB+flags output become one
OptiX launch. Times are the GPU time of the launches from Dr.Jit's kernel history (CUDA events),
inputs made resident before the timed region. One-time costs (OptiX context and pipeline, first
kernels) are paid when the backend is made (Backend.warm_up); warm-up frames absorb any recompile.
Dr.Jit compiles each new kernel on its first launch and keeps it in its disk cache (~/.drjit):
the first launches are announced as a compile when they last (rtbench.core.compiling), after the
device's context is made, so that a cached start (milliseconds) says nothing.

``OptixBackend(variant="llvm_ad_rgb")`` runs the same code on the CPU (Mitsuba's Embree path):
the tests use it where there is no GPU.
"""

from __future__ import annotations

import ctypes
import functools
import time

import numpy as np

from rtbench.core.camera import AMBIENT, BACKGROUND, check_resolution
from rtbench.core.errors import RtbenchError

from .base import Backend, Frame, Hits, OnDevice, Prepared, Timer

try:
    import drjit as dr
    import mitsuba as mi
except ImportError:  # the registry then says why, via unavailable()
    mi = dr = None

F32 = np.float32
VARIANT = "cuda_ad_rgb"


@functools.lru_cache(maxsize=None)
def unavailable() -> str | None:
    if mi is None:
        return "needs mitsuba and drjit (pip install 'rtbench[optix]': mitsuba==3.9.1, drjit==1.5.0)"
    if not dr.has_backend(dr.JitBackend.CUDA):
        return "Dr.Jit found no CUDA GPU/driver (drjit.has_backend(CUDA) is False)"
    try:
        ctypes.CDLL("libnvoptix.so.1")
    except OSError:
        return ("the NVIDIA driver's OptiX library libnvoptix.so.1 is missing (in a container, "
                "NVIDIA_DRIVER_CAPABILITIES must include 'graphics')")
    try:  # one triangle, one ray: OptiX's context and pipeline really work on this GPU
        mi.set_variant(VARIANT)
        _context()
        with _first_launch(VARIANT):
            s = _scene(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], F32), np.array([[0, 1, 2]], np.int32))
            ray = mi.Ray3f(mi.Point3f(0.2, 0.2, -1.0), mi.Vector3f(0.0, 0.0, 1.0))
            t = s.ray_intersect_preliminary(ray).t.numpy()
    except Exception as e:  # Mitsuba raises RuntimeError/Exception with OptiX's message
        return f"OptiX did not run on this GPU: {str(e).splitlines()[0][:160]}"
    if not np.allclose(t, 1.0):
        return f"OptiX answered a test ray wrongly (t = {t}, expected 1)"
    return None


def _context():
    """The device's context and stream, made by a copy to the device (no kernel, nothing to
    compile): its time is no compile's."""
    x = mi.Float(np.zeros(4, F32))
    dr.eval(x)
    dr.sync_thread()


def _first_launch(variant):
    """Dr.Jit's kernels compiled on their first launch (or loaded from ~/.drjit): a compile section,
    told only when it lasts past a cached load's milliseconds."""
    from rtbench.core import compiling

    return compiling.section(announce_after=1.0, what="optix" if variant.startswith("cuda") else "optix llvm")


def _scene(vertices, faces):
    mesh = mi.Mesh("rtbench", len(vertices), len(faces), has_vertex_normals=False, has_vertex_texcoords=False)
    params = mi.traverse(mesh)
    params["vertex_positions"] = mi.Float(np.ascontiguousarray(vertices, F32).reshape(-1))
    params["faces"] = mi.UInt32(np.ascontiguousarray(faces, np.uint32).reshape(-1))
    params.update()
    return mi.load_dict({"type": "scene", "mesh": mesh})


class _Data:
    def __init__(self, scene, verts, faces):
        self.scene, self.verts, self.faces = scene, verts, faces
        self.rays = {}  # (camera, width, height, y0, y1) -> resident directions of that frame


class OptixBackend(Backend):
    name = "optix"
    kind = "gpu"
    effects_device = True  # render_effects(): every bounce on the GPU (tracers/cuda/effects.py)
    own_bvh = True  # OptiX builds its own acceleration structure
    device_trace = True  # trace_device / occluded_device on cupy arrays (DLPack)
    device_timing = "cuda events (dr.jit kernel history)"
    rt_cores = True  # hardware traversal on RT cores where the GPU has them, else OptiX's software traversal
    requires = ("mitsuba", "drjit")
    split_rows = True
    error_modules = ("drjit", "mitsuba")
    counts = False  # OptiX exposes no node/triangle counters
    timed_occlusion = True

    unavailable = staticmethod(unavailable)

    def __init__(self, variant: str = VARIANT):
        if mi is None:
            raise RtbenchError(unavailable())
        try:
            mi.set_variant(variant)
        except Exception as e:
            raise RtbenchError(f"mitsuba variant '{variant}' unavailable: {str(e).splitlines()[0][:120]}") from None
        self.variant = variant
        self.gpu = variant.startswith("cuda")
        self.warm_up()

    def warm_up(self) -> None:
        """The usual one-triangle frame and shadow rays, and one traced ray (its own kernel), after
        the device's context: their first launches compile (announced when they last)."""
        _context()
        with _first_launch(self.variant):
            prep = self._warm_up_frame()
            self.trace(prep, np.array([[0, 0, -1]], F32), np.array([[0, 0, 1]], F32))

    def describe(self):
        return {"mitsuba": mi.__version__, "drjit": dr.__version__, "variant": self.variant}

    # -- timing: GPU time of the JIT launches (CUDA events in Dr.Jit; wall time on LLVM)
    def _eval_timed(self, *values) -> float:
        dr.sync_thread()
        dr.kernel_history_clear()
        with dr.scoped_set_flag(dr.JitFlag.KernelHistory, True):
            dr.eval(*values)
            dr.sync_thread()
            hist = dr.kernel_history([dr.KernelType.JIT])
        self.last_launches = [float(h.get("execution_time", 0.0)) for h in hist]  # ms per launch
        return float(sum(self.last_launches))

    def _float(self, a, what):
        try:
            x = mi.Float(np.ascontiguousarray(a, F32).reshape(-1))
            dr.eval(x)
            return x
        except Exception as e:
            raise RtbenchError(f"optix: could not put {what} on the device "
                               f"({np.asarray(a).nbytes / 2**20:.1f} MiB): {str(e).splitlines()[0][:100]}") from None

    def prepare(self, scene, bvh=None, builder="binned"):
        # Mitsuba/OptiX builds its own acceleration structure; ``bvh``/``builder`` do not apply.
        mi.set_variant(self.variant)
        t0 = time.perf_counter()
        verts = self._float(scene.vertices, "vertices")
        faces = mi.UInt32(np.ascontiguousarray(scene.faces, np.uint32).reshape(-1))
        dr.eval(faces)
        dr.sync_thread()
        t1 = time.perf_counter()
        try:
            s = _scene(scene.vertices, scene.faces)
            dr.sync_thread()
        except Exception as e:
            raise RtbenchError(f"optix: scene build failed: {str(e).splitlines()[0][:160]}") from None
        t2 = time.perf_counter()
        return Prepared(scene, _Data(s, verts, faces), {"upload_ms": (t1 - t0) * 1e3, "build_ms": (t2 - t1) * 1e3})

    def _rays(self, origins, dirs, tmax):
        n = len(origins)
        o = np.ascontiguousarray(origins, F32)
        d = np.ascontiguousarray(dirs, F32)
        oo = [self._float(o[:, c], "ray origins") for c in range(3)]
        dd = [self._float(d[:, c], "ray directions") for c in range(3)]
        ray = mi.Ray3f(mi.Point3f(*oo), mi.Vector3f(*dd))
        if tmax is not None:
            ray.maxt = self._float(np.broadcast_to(np.asarray(tmax, F32), (n,)), "ray tmax")
        return ray

    def trace(self, prep, origins, dirs, tmax=None):
        ray = self._rays(origins, dirs, tmax)
        pi = prep.data.scene.ray_intersect_preliminary(ray, coherent=True)
        hit = pi.is_valid()
        tri = dr.select(hit, mi.Int32(pi.prim_index), -1)
        t = dr.select(hit, pi.t, dr.inf)
        u = dr.select(hit, pi.prim_uv.x, 0.0)
        v = dr.select(hit, pi.prim_uv.y, 0.0)
        ms = self._eval_timed(t, tri, u, v)
        return Hits(t.numpy().astype(F32), tri.numpy().astype(np.int32), u.numpy().astype(F32),
                    v.numpy().astype(F32), trace_ms=ms)

    def occluded(self, prep, origins, dirs, tmax):
        ray = self._rays(origins, dirs, tmax)
        occ = prep.data.scene.ray_test(ray)
        self.last_occluded_ms = self._eval_timed(occ)
        return occ.numpy().astype(bool)

    # -- device rays: cupy arrays in and out, through Dr.Jit arrays over the same memory

    interop = "dlpack"  # how trace_device's arrays crossed: "dlpack" (device memory) or "host" (copied)

    def _from_cupy(self, a):
        """A Dr.Jit Float over cupy array ``a``'s memory (the constructor takes DLPack producers,
        zero-copy where it can); through the host where this Dr.Jit cannot (interop says so)."""
        import cupy

        a = cupy.ascontiguousarray(a, dtype=cupy.float32).reshape(-1)
        try:
            return mi.Float(a)
        except Exception:  # noqa: BLE001  an older Dr.Jit: through the host, and say so
            self.interop = "host"
            return mi.Float(cupy.asnumpy(a))

    def _to_cupy(self, x, dtype):
        import cupy

        try:
            return cupy.from_dlpack(x).astype(dtype, copy=True)  # Dr.Jit arrays export DLPack
        except Exception:  # noqa: BLE001
            self.interop = "host"
            return cupy.asarray(np.asarray(x.numpy(), dtype))

    def _device_ray(self, o, d, tmax):
        """mi.Ray3f of (N, 3) cupy origins and directions: each a flat Float over the cupy
        memory, read as 3-vectors by a gather (Dr.Jit fuses it into the trace's launch)."""
        import cupy

        cupy.cuda.get_current_stream().synchronize()  # cupy's writes land before Dr.Jit reads them
        n = len(o)
        idx = dr.arange(mi.UInt32, n)
        po = dr.gather(mi.Point3f, self._from_cupy(o), idx)
        vd = dr.gather(mi.Vector3f, self._from_cupy(d), idx)
        ray = mi.Ray3f(po, vd)
        if tmax is not None:
            ray.maxt = self._from_cupy(cupy.broadcast_to(cupy.asarray(tmax, cupy.float32), (n,)))
        return ray

    def _eval_device(self, timed_, *values) -> float:
        ms = self._eval_timed(*values) if timed_ else (dr.eval(*values) or 0.0)
        dr.sync_thread()
        return ms

    def trace_device(self, prep, o, d, tmax=None, any_hit: bool = False, timed_: bool = True):
        """Rays in cupy arrays: (t, tri, ms) as cupy arrays, through ray_intersect_preliminary
        (or, any_hit, ray_test) on Dr.Jit arrays over the same device memory (DLPack); ms the
        GPU time of Dr.Jit's launches (its kernel history: CUDA events)."""
        if any_hit:
            import cupy

            occ, ms = self.occluded_device(prep, o, d, tmax, timed_)
            return None, cupy.where(occ, 0, -1).astype(cupy.int32), ms
        if len(o) == 0:
            import cupy

            return cupy.empty(0, cupy.float32), cupy.empty(0, cupy.int32), 0.0
        pi = prep.data.scene.ray_intersect_preliminary(self._device_ray(o, d, tmax), coherent=False)
        hit = pi.is_valid()
        tri = dr.select(hit, mi.Int32(pi.prim_index), -1)
        t = dr.select(hit, pi.t, dr.inf)
        ms = self._eval_device(timed_, t, tri)
        return self._to_cupy(t, np.float32), self._to_cupy(tri, np.int32), ms

    def occluded_device(self, prep, o, d, tmax, timed_: bool = True):
        """Occlusion of rays in cupy arrays (scene.ray_test): (cupy bool array, GPU ms)."""
        import cupy

        if len(o) == 0:
            return cupy.zeros(0, bool), 0.0
        occ = prep.data.scene.ray_test(self._device_ray(o, d, tmax))
        ms = self._eval_device(timed_, occ)
        return self._to_cupy(dr.select(occ, mi.Int32(1), mi.Int32(0)), np.int32) != 0, ms

    def render_effects(self, prep, camera, width, height, settings, record=False, rows=None, timed_: bool = False):
        """rtbench.core.effects' frame on the device (tracers/cuda/effects.py), where cupy is
        here; else the host pipeline (effects.render_host)."""
        from rtbench.core import effects

        from .cuda import unavailable as no_cupy

        if not self.variant.startswith("cuda") or no_cupy() is not None:
            t0 = time.perf_counter()
            res = effects.render_host(self, prep, camera, width, height, settings, record, rows)
            return {"result": res, "frame_ms": (time.perf_counter() - t0) * 1e3}
        from .cuda.effects import render_on_device

        return render_on_device(self, prep, camera, width, height, settings, record, rows, timed_)

    def _frame(self, data, camera, d, eps, albedo):
        """rtbench/shading.py in Dr.Jit; returns one UInt32 per pixel: R | G<<8 | B<<16 | flags<<24."""
        UInt32, Float = mi.UInt32, mi.Float
        op = lambda v: dr.opaque(Float, float(v))  # noqa: E731  (no recompiles for new values)
        ox, oy, oz = (op(c) for c in camera.position)
        lx0, ly0, lz0 = (op(c) for c in camera.light)
        pi = data.scene.ray_intersect_preliminary(mi.Ray3f(mi.Point3f(ox, oy, oz), d), coherent=True)
        hit = pi.is_valid()
        f = dr.select(hit, pi.prim_index, 0) * 3
        i0 = dr.gather(UInt32, data.faces, f, hit)
        i1 = dr.gather(UInt32, data.faces, f + 1, hit)
        i2 = dr.gather(UInt32, data.faces, f + 2, hit)
        p0 = dr.gather(mi.Vector3f, data.verts, i0, hit)
        e1 = dr.gather(mi.Vector3f, data.verts, i1, hit) - p0
        e2 = dr.gather(mi.Vector3f, data.verts, i2, hit) - p0
        nx = e1.y * e2.z - e1.z * e2.y
        ny = e1.z * e2.x - e1.x * e2.z
        nz = e1.x * e2.y - e1.y * e2.x
        ln = dr.sqrt((nx * nx + ny * ny) + nz * nz)
        nx, ny, nz = nx / ln, ny / ln, nz / ln
        flip = (nx * d.x + ny * d.y) + nz * d.z > 0
        nx, ny, nz = dr.select(flip, -nx, nx), dr.select(flip, -ny, ny), dr.select(flip, -nz, nz)
        t = pi.t
        px, py, pz = ox + t * d.x, oy + t * d.y, oz + t * d.z
        lx, ly, lz = lx0 - px, ly0 - py, lz0 - pz
        dist = dr.sqrt((lx * lx + ly * ly) + lz * lz)
        lx, ly, lz = lx / dist, ly / dist, lz / dist
        ndl = (nx * lx + ny * ly) + nz * lz
        shadow = hit & (ndl > 0)
        sray = mi.Ray3f(mi.Point3f(px + eps * nx, py + eps * ny, pz + eps * nz), mi.Vector3f(lx, ly, lz))
        sray.maxt = dist
        occ = data.scene.ray_test(sray, shadow)
        lit = dr.select(shadow & ~occ, ndl, 0.0)
        s = op(AMBIENT) + (1.0 - op(AMBIENT)) * lit
        out = dr.select(hit, UInt32(1 << 24), UInt32(0)) | dr.select(shadow, UInt32(2 << 24), UInt32(0))
        for ch in range(3):
            c = dr.select(hit, s * albedo[ch], op(BACKGROUND[ch]))
            c = dr.select(c > 1.0, 1.0, dr.select(c < 0.0, 0.0, c))  # clip; dr.minimum needs LLVM >= 16 on CPU
            out |= UInt32(c * 255.0 + 0.5) << (8 * ch)
        return out

    def _frame_gpu(self, prep, camera, width, height, rows):
        """One timed frame left on the GPU: (packed RGB + flags, one uint32 a pixel; GPU ms)."""
        y0, y1 = rows or (0, height)
        data, scene = prep.data, prep.scene
        key = (camera, width, height, y0, y1)
        if key not in data.rays:
            _, d = camera.rays(width, height)  # every primary ray starts at the camera
            d = d[y0 * width:y1 * width]
            data.rays = {key: mi.Vector3f(*(self._float(d[:, c], "rays") for c in range(3)))}
        d = data.rays[key]
        albedo = [dr.opaque(mi.Float, float(c)) for c in scene.color]
        out = self._frame(data, camera, d, dr.opaque(mi.Float, float(F32(scene.ray_epsilon))), albedo)
        return out, self._eval_timed(out)

    @staticmethod
    def _pixels(out, rows, width):
        return out.numpy().astype(np.uint32).view(np.uint8).reshape(rows, width, 4)

    def render_view(self, prep, camera, width, height):
        """The frame left on the GPU for the live view: (its RGBA image, fetched once by the
        encoder, the 4th byte the flags; GPU ms)."""
        width, height = check_resolution(width, height)
        out, ms = self._frame_gpu(prep, camera, width, height, None)
        return OnDevice(lambda: self._pixels(out, height, width)), ms

    def render(self, prep, camera, width, height, rows=None):
        width, height = check_resolution(width, height)
        y0, y1 = rows or (0, height)
        with Timer() as total:
            out, ms = self._frame_gpu(prep, camera, width, height, rows)
            with Timer() as dl:
                px = self._pixels(out, y1 - y0, width)
        image = np.ascontiguousarray(px[:, :, :3])
        fl = px[:, :, 3]
        hits = int(np.count_nonzero(fl & 1))
        shadow = int(np.count_nonzero(fl & 2))
        return Frame(image, rays=(y1 - y0) * width + shadow,
                     timings={"frame_ms": ms, "download_ms": dl.ms, "end_to_end_ms": total.ms},
                     counters={"hits": hits, "shadow_rays": shadow})
