"""A third-party rtbench backend, as small as one can be: every ray against every triangle in
numpy (float64). tests/test_backend_plugins.py installs it through an entry point in the group
``rtbench.backends``, without editing rtbench. Only for tiny scenes: O(rays x triangles)."""

import numpy as np

from rtbench.core import shading
from rtbench.core.camera import check_resolution
from rtbench.tracers.base import Backend, Frame, Hits, Prepared, Timer


class ToyBackend(Backend):
    name = "toy"
    own_bvh = True  # needs no BVH: rtbench builds none for it
    requires = ("numpy",)

    def prepare(self, scene, bvh=None, builder="binned"):
        return Prepared(scene, np.asarray(scene.triangles, np.float64))

    def _closest(self, tris, o, d, tmax):
        """Per ray: (t, triangle, u, v) of the closest Moeller-Trumbore hit in (0, tmax)."""
        v0, e1, e2 = tris[:, 0], tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]
        n = len(o)
        t, tri = np.full(n, np.inf), np.full(n, -1, np.int32)
        u, v = np.zeros(n), np.zeros(n)
        for lo in range(0, n, 256):
            sl = slice(lo, min(n, lo + 256))
            dd, s = d[sl, None, :], o[sl, None, :] - v0[None]
            q = np.cross(dd, e2[None])
            a = (e1[None] * q).sum(-1)
            with np.errstate(divide="ignore", invalid="ignore"):
                f = 1.0 / a
                uu = f * (s * q).sum(-1)
                r = np.cross(s, e1[None])
                vv = f * (dd * r).sum(-1)
                tt = f * (e2[None] * r).sum(-1)
            ok = (a != 0) & (uu >= 0) & (vv >= 0) & (uu + vv <= 1) & (tt > 0) & (tt < tmax[sl, None])
            tt = np.where(ok, tt, np.inf)
            k = tt.argmin(axis=1)
            rows = np.arange(len(k))
            hit = np.isfinite(tt[rows, k])
            t[sl] = np.where(hit, tt[rows, k], np.inf)
            tri[sl] = np.where(hit, k, -1)
            u[sl], v[sl] = uu[rows, k], vv[rows, k]
        return t, tri, u, v

    def trace(self, prep, origins, dirs, tmax=None):
        o, d = np.asarray(origins, np.float64), np.asarray(dirs, np.float64)
        tm = np.full(len(o), np.inf) if tmax is None else np.broadcast_to(np.asarray(tmax, np.float64), (len(o),))
        with Timer() as tm_:
            t, tri, u, v = self._closest(prep.data, o, d, tm)
        return Hits(t.astype(np.float32), tri, u.astype(np.float32), v.astype(np.float32), trace_ms=tm_.ms)

    def occluded(self, prep, origins, dirs, tmax):
        return self.trace(prep, origins, dirs, tmax).tri >= 0

    def render(self, prep, camera, width, height, rows=None):
        width, height = check_resolution(width, height)
        y0, y1 = rows or (0, height)
        scene = prep.scene
        with Timer() as fr:
            o, d = camera.rays(width, height)
            o, d = o[y0 * width:y1 * width], d[y0 * width:y1 * width]
            h = self.trace(prep, o, d)
            idx, so, sd, st, ndl = shading.shadow_rays(scene.triangles, camera.light, scene.ray_epsilon, o, d, h.t, h.tri)
            occ = self.occluded(prep, so, sd, st)
            img = shading.compose(len(o), width, y1 - y0, scene.color, h.tri, idx, ndl, occ)
        return Frame(img, rays=len(o) + len(so), timings={"frame_ms": fr.ms, "end_to_end_ms": fr.ms},
                     counters={"hits": int((h.tri >= 0).sum()), "shadow_rays": int(len(so))})
