"""Embree 4 through embreex: the reference for correctness and CPU speed.

Called directly on batched float32 arrays, split across a thread pool: embreex releases the GIL
while it traces, so every core works.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from importlib.metadata import version

import numpy as np

from rtbench.core import shading
from rtbench.core.camera import check_resolution

from .base import Backend, Frame, Hits, Prepared, Timer

from embreex import rtcore_scene as rtcs  # noqa: E402  (ImportError -> 'unavailable')
from embreex.mesh_construction import TriangleMesh  # noqa: E402

CHUNK = 1 << 15


def _embree_version() -> str:
    """The Embree library's own version, which embreex's device prints ("Embree version: 4.4.0")."""
    from embreex.rtcore import EmbreeDevice

    return repr(EmbreeDevice()).split(":")[-1].strip() or "?"


class EmbreeBackend(Backend):
    name = "embree"
    kind = "cpu"
    own_bvh = True  # Embree builds its own BVH
    requires = ("embreex",)

    def __init__(self, threads: int | None = None):
        self.threads = threads or os.cpu_count() or 1
        self.pool = ThreadPoolExecutor(self.threads)

    def describe(self):
        return {"embree": _embree_version(), "embreex": version("embreex"), "threads": self.threads}

    def prepare(self, scene, bvh=None, builder="binned"):
        with Timer() as tm:
            s = rtcs.EmbreeScene()
            TriangleMesh(s, scene.vertices, scene.faces)
            # Embree builds lazily on the first query: force it so that build time is build time.
            s.run(np.zeros((1, 3), np.float32), np.ones((1, 3), np.float32), output=0)
        return Prepared(scene, s, {"build_ms": tm.ms, "upload_ms": 0.0})

    def _chunks(self, n):
        size = max(CHUNK, -(-n // (self.threads * 4)))
        return [slice(i, min(n, i + size)) for i in range(0, n, size)]

    def trace(self, prep, origins, dirs, tmax=None):
        s = prep.data
        o = np.ascontiguousarray(origins, np.float32)
        d = np.ascontiguousarray(dirs, np.float32)
        n = len(o)
        tm_ = None if tmax is None else np.array(np.broadcast_to(tmax, (n,)), np.float32)
        t = np.empty(n, np.float32)
        tri = np.empty(n, np.int32)
        u = np.empty(n, np.float32)
        v = np.empty(n, np.float32)

        def work(sl):
            r = s.run(o[sl], d[sl], dists=None if tm_ is None else tm_[sl], output=1)
            tri[sl] = r["primID"]
            t[sl] = np.where(r["primID"] >= 0, r["tfar"], np.inf)
            u[sl], v[sl] = r["u"], r["v"]

        with Timer() as tm:
            list(self.pool.map(work, self._chunks(n)))
        return Hits(t, tri, u, v, trace_ms=tm.ms)

    def occluded(self, prep, origins, dirs, tmax):
        s = prep.data
        o = np.ascontiguousarray(origins, np.float32)
        d = np.ascontiguousarray(dirs, np.float32)
        n = len(o)
        tm_ = np.array(np.broadcast_to(tmax, (n,)), np.float32)
        out = np.empty(n, bool)

        def work(sl):
            out[sl] = s.run(o[sl], d[sl], dists=tm_[sl], query="OCCLUDED") >= 0

        list(self.pool.map(work, self._chunks(n)))
        return out

    def render(self, prep, camera, width, height, rows=None):
        width, height = check_resolution(width, height)
        y0, y1 = rows or (0, height)
        scene = prep.scene
        with Timer() as total:
            o, d = camera.rays(width, height)
            o, d = o[y0 * width:y1 * width], d[y0 * width:y1 * width]
            # frame_ms starts with the rays made, as in every backend (the GPU kernels make
            # theirs in the kernel, numba and the peers outside their timed part).
            with Timer() as fr:
                with Timer() as tp:
                    h = self.trace(prep, o, d)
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

    def close(self):
        self.pool.shutdown(wait=False)
