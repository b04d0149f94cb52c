"""Embree 4: the reference for correctness and CPU speed.

Two paths to the same library (the one the embreex wheel ships), the same scene build and so the
same hits:
- packets (``embree``, where libembree4 loads through ctypes): rays packed into K-wide packets
  (K = 8 for given rays, 16 for a frame's; either on request) inside numba's parallel kernels and
  traced with rtcIntersectK / rtcOccludedK, no Python per packet (rtbench.tracers.embree_packets);
  a frame is one kernel whose packets are image tiles (4x4 for 16), so each packet is coherent;
- embreex (``embree-embreex``, and ``embree``'s fallback where the library cannot be loaded):
  embreex's per-ray calls on batched float32 arrays, split across a thread pool (embreex releases
  the GIL while it traces).
``rtbench backends`` says which path ``embree`` takes here and why.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from importlib.metadata import PackageNotFoundError, version

import numba as nb
import numpy as np

from rtbench.core import shading
from rtbench.core.camera import AMBIENT, BACKGROUND, check_resolution

from . import embree_lib, embree_packets
from .base import Backend, Frame, Hits, Prepared, Timer

CHUNK = 1 << 15  # rays per embreex call
NO_TMAX = np.float32(1e37)  # embreex's tfar when given no distances: both paths trace the same rays


def _embreex_missing() -> str | None:
    try:
        import embreex.mesh_construction  # noqa: F401
        import embreex.rtcore_scene  # noqa: F401
    except ImportError as e:
        return (f"needs the Python package 'embreex' ({str(e).splitlines()[0]}); it has wheels for Linux x86-64, "
                "macOS and Windows x86-64, elsewhere `pip install embreex` builds it from source; numba is the "
                "CPU backend meanwhile")
    return None


def _embreex_version() -> str | None:
    try:
        return version("embreex")
    except PackageNotFoundError:
        return None


def _tmax(tmax, n):
    """tmax as n writable float32 (embreex writes its distances buffer)."""
    t = np.asarray(tmax, np.float32)
    if t.shape == (n,) and t.flags.c_contiguous and t.flags.writeable:
        return t
    return np.array(np.broadcast_to(t, (n,)), np.float32)


def _frame_args(scene, camera):
    """The fused frame kernel's camera, scene and shading arguments, as the host pipeline's."""
    f = lambda v: np.asarray(v, np.float32)  # noqa: E731
    return (f(camera.position), f(camera.direction), f(camera.x_direction), f(camera.y_direction),
            np.float32(camera.x_scale), np.float32(camera.y_scale), scene.triangles, f(camera.light),
            np.float32(scene.ray_epsilon), f(scene.color), f(BACKGROUND), np.float32(AMBIENT),
            np.float32(1 - AMBIENT))


class EmbreeBackend(Backend):
    name = "embree"
    kind = "cpu"
    own_bvh = True  # Embree builds its own BVH
    requires = ("embreex",)
    split_rows = True
    # Trace through Embree's packet API when libembree4 loads (else through embreex).
    packets = True
    # Packet path: a frame is one kernel (rays made, traced, shaded, shadow-traced and written per
    # tile, rtbench.tracers.embree_packets.render); False: the host pipeline (trace, then
    # rtbench.core.shading's kernels, occluded, compose), the same image bit for bit.
    fused = True
    # Rays a packet (where the CPU has the width natively): trace()/occluded() on given rays, and
    # the frame's kernel (whose rays are made in SIMD per packet). On the 2-core AVX-512 machine
    # 8-wide traced given rays fastest and 16-wide made the fastest frames (docs/cpu-notes.md);
    # benchmarks/bench_cpu.py times every width.
    packet_width = 8
    frame_packet_width = 16

    @classmethod
    def unavailable(cls) -> str | None:
        if cls.packets and embree_lib.load() is not None:
            return None
        return _embreex_missing()

    def __init__(self, threads: int | None = None, packet_width: int | None = None, frame_width: int | None = None):
        self.threads = threads or os.cpu_count() or 1
        self.lib = embree_lib.load() if self.packets else None
        if self.lib is not None:
            native = self.lib.native_widths
            pick = lambda k: k if k in native else max(native)  # noqa: E731
            self.K = packet_width or pick(self.packet_width)
            self.KF = frame_width or packet_width or pick(self.frame_packet_width)
            if self.K not in (4, 8, 16) or self.KF not in (4, 8, 16):
                raise ValueError("packet width must be 4, 8 or 16")
            self.tile = embree_packets.TILES[self.K]
            self.frame_tile = embree_packets.TILES[self.KF]
            self._fn = {f"{q}{k}": self.lib.address(f"rtc{q}{k}") for q in ("Intersect", "Occluded")
                        for k in {self.K, self.KF}}
            self.pool = None
        else:
            self.pool = ThreadPoolExecutor(self.threads)

    @property
    def path(self) -> str:
        """Which path traces, and why: for ``rtbench backends`` and run metadata."""
        if self.lib is not None:
            return (f"packets: rtcIntersect{self.K}/rtcOccluded{self.K} from numba, frames by "
                    f"rtcIntersect{self.KF}/rtcOccluded{self.KF} in {self.frame_tile[0]}x{self.frame_tile[1]} tiles "
                    f"({self.lib.path})")
        if not self.packets:
            return "embreex: per-ray calls (the packet path's check)"
        return f"embreex: per-ray calls ({embree_lib.why_not()})"

    def describe(self):
        out = {"embree": self.lib.version if self.lib else _embreex_library_version(), "path": self.path}
        if _embreex_version():
            out["embreex"] = _embreex_version()
        out["threads"] = self.threads
        return out

    def _workers(self) -> int:
        return max(1, min(self.threads, nb.get_num_threads()))

    # --- scene ---------------------------------------------------------------------------------

    def prepare(self, scene, bvh=None, builder="binned"):
        with Timer() as tm:
            if self.lib is not None:
                s = embree_lib.Scene(self.lib, scene.vertices, scene.faces)
            else:
                from embreex import rtcore_scene as rtcs
                from embreex.mesh_construction import TriangleMesh

                s = rtcs.EmbreeScene()
                TriangleMesh(s, scene.vertices, scene.faces)
                # Embree builds lazily on the first query: force it so that build time is build time.
                s.run(np.zeros((1, 3), np.float32), np.ones((1, 3), np.float32), output=0)
        return Prepared(scene, s, {"build_ms": tm.ms, "upload_ms": 0.0})

    # --- rays ----------------------------------------------------------------------------------

    def trace(self, prep, origins, dirs, tmax=None, width: int = 0):
        """Closest hits. ``width`` > 0 (packet path): the rays are a row-major image of that
        width, traced in tiles; else K consecutive rays a packet."""
        o = np.ascontiguousarray(origins, np.float32)
        d = np.ascontiguousarray(dirs, np.float32)
        n = len(o)
        if width <= 0 or n % width:  # not whole rows of an image: K consecutive rays a packet
            width = 0
        tm_ = np.full(1, NO_TMAX) if tmax is None else _tmax(tmax, n)
        t = np.empty(n, np.float32)
        tri = np.empty(n, np.int32)
        u = np.empty(n, np.float32)
        v = np.empty(n, np.float32)
        with Timer() as tm:
            if self.lib is not None:
                tw, th = self.tile
                embree_packets.intersect(self._fn[f"Intersect{self.K}"], prep.data.handle, 0, self.K, tw, th, width,
                                           o, d, tm_, t, tri, u, v, self._workers())
            else:
                self._embreex_trace(prep.data, o, d, None if tmax is None else tm_, t, tri, u, v)
        return Hits(t, tri, u, v, trace_ms=tm.ms)

    def occluded(self, prep, origins, dirs, tmax):
        o = np.ascontiguousarray(origins, np.float32)
        d = np.ascontiguousarray(dirs, np.float32)
        n = len(o)
        tm_ = _tmax(tmax, n)
        out = np.empty(n, bool)
        if self.lib is not None:
            embree_packets.occluded(self._fn[f"Occluded{self.K}"], prep.data.handle, 0, self.K, o, d, tm_, out,
                                      self._workers())
            return out
        s = prep.data

        def work(sl):
            out[sl] = s.run(o[sl], d[sl], dists=tm_[sl], query="OCCLUDED") >= 0

        list(self.pool.map(work, self._chunks(n)))
        return out

    def _chunks(self, n):
        size = max(CHUNK, -(-n // (self.threads * 4)))
        return [slice(i, min(n, i + size)) for i in range(0, n, size)]

    def _embreex_trace(self, s, o, d, tm_, t, tri, u, v):
        def work(sl):
            r = s.run(o[sl], d[sl], dists=None if tm_ is None else tm_[sl], output=1)
            tri[sl] = r["primID"]
            t[sl] = np.where(r["primID"] >= 0, r["tfar"], np.inf)
            u[sl], v[sl] = r["u"], r["v"]

        list(self.pool.map(work, self._chunks(len(o))))

    # --- the frame -----------------------------------------------------------------------------

    def render(self, prep, camera, width, height, rows=None):
        width, height = check_resolution(width, height)
        y0, y1 = rows or (0, height)
        if self.lib is not None and self.fused:
            return self._render_packets(prep, camera, width, height, y0, y1)
        scene = prep.scene
        with Timer() as total:
            o, d = camera.rays(width, height)
            o, d = o[y0 * width:y1 * width], d[y0 * width:y1 * width]
            # frame_ms starts with the rays made, as in every backend (the GPU kernels make
            # theirs in the kernel, numba and the peers outside their timed part).
            with Timer() as fr:
                with Timer() as tp:
                    h = self.trace(prep, o, d, width=width)
                idx, so, sd, st, ndl = shading.shadow_rays(scene.triangles, camera.light, scene.ray_epsilon, o, d,
                                                           h.t, h.tri)
                with Timer() as ts:
                    occ = self.occluded(prep, so, sd, st)
                img = shading.compose(len(o), width, height, scene.color, h.tri, idx, ndl, occ)
        return Frame(
            img,
            rays=len(o) + len(so),
            timings={"frame_ms": fr.ms, "end_to_end_ms": total.ms, "primary_ms": tp.ms, "shadow_ms": ts.ms},
            counters={"hits": int((h.tri >= 0).sum()), "shadow_rays": int(len(so))},
        )

    def _render_packets(self, prep, camera, width, height, y0, y1):
        scene = prep.scene
        with Timer() as total:
            img = np.empty((y1 - y0, width, 3), np.uint8)
            workers = self._workers()
            stats = np.zeros((workers, 2), np.int64)
            args = _frame_args(scene, camera)
            tw, th = self.frame_tile
            with Timer() as fr:  # the rays are made inside, so frame_ms spans them too
                embree_packets.render(self._fn[f"Intersect{self.KF}"], self._fn[f"Occluded{self.KF}"],
                                      prep.data.handle, 0, self.KF,
                                      tw, th, width, height, y0, y1, *args, img, stats, workers)
        hits, shadow = (int(x) for x in stats.sum(axis=0))
        return Frame(img, rays=img.shape[0] * width + shadow,
                     timings={"frame_ms": fr.ms, "end_to_end_ms": total.ms},
                     counters={"hits": hits, "shadow_rays": shadow})

    def close(self):
        if self.pool is not None:
            self.pool.shutdown(wait=False)


class EmbreexBackend(EmbreeBackend):
    """The same library through embreex's per-ray calls: the packet path's check
    (``rtbench compare --backend embree --reference embree-embreex`` agrees exactly) and its
    speed-up's baseline."""

    name = "embree-embreex"
    packets = False


def _embreex_library_version() -> str:
    """The Embree library's own version, which embreex's device prints ("Embree version: 4.4.0")."""
    from embreex.rtcore import EmbreeDevice

    return repr(EmbreeDevice()).split(":")[-1].strip() or "?"

