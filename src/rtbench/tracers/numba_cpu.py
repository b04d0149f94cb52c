"""Parallel CPU tracer in numba over the shared flattened BVH (rtbench.core.bvh.layout.BVH_NODE).

Traversal, as in every backend: fixed stack of STACK_SIZE, nearest child first, a popped node
skipped when its entry distance is beyond the closest hit, counters of nodes visited and
triangles tested. Moeller-Trumbore as Listing 4.2 (the parallel test is det == 0: an absolute
epsilon would reject every triangle of a scene scaled small), with edge tests widened by their
rounding bound so that no ray slips between two triangles sharing an edge. Slab test in the robust form
with the far distance widened by a few ulps, so flat boxes (the plane) are never missed.
"""

from __future__ import annotations

import os
from importlib.metadata import version

import numba as nb
import numpy as np

from rtbench.core import bvh as bvhmod
from rtbench.core.bvh.layout import STACK_SIZE
from rtbench.core.camera import AMBIENT, BACKGROUND, check_resolution
from rtbench.core.parallel import serialised
from rtbench.core.refine import _smooth, check_step, fill_pixel
from rtbench.core.shading import shade_hit

from .base import Backend, Frame, Hits, Prepared, Timer

F32 = np.float32
INF = np.float32(np.inf)
FAR_WIDEN = np.float32(1.0 + 4.0 * 2.0**-23)
# The edge test's slack in float32 unit roundoffs (see _mt): 1 already closes every crack the
# tests find; 4 leaves room for the rounding the bound leaves out.
EDGE_ULPS = 4
EDGE_TOL = np.float32(EDGE_ULPS * 2.0**-24)


@nb.njit(inline="always", cache=True)
def _inv(x):
    if x == 0:
        return np.float32(1e30)
    return np.float32(1.0) / x


@nb.njit(inline="always", cache=True)
def _slab(nf, c, ox, oy, oz, ix, iy, iz, tmax):
    """Entry distance of the ray into box c, or inf when it misses within [0, tmax]."""
    t0 = (nf[c, 0] - ox) * ix
    t1 = (nf[c, 4] - ox) * ix
    tn = min(t0, t1)
    tf = max(t0, t1)
    t0 = (nf[c, 1] - oy) * iy
    t1 = (nf[c, 5] - oy) * iy
    tn = max(tn, min(t0, t1))
    tf = min(tf, max(t0, t1))
    t0 = (nf[c, 2] - oz) * iz
    t1 = (nf[c, 6] - oz) * iz
    tn = max(tn, min(t0, t1))
    tf = min(tf, max(t0, t1)) * FAR_WIDEN
    tn = max(tn, np.float32(0.0))
    tf = min(tf, tmax)
    return tn if tn <= tf else INF


@nb.njit(inline="always", cache=True)
def _mt(tr, k, ox, oy, oz, dx, dy, dz):
    """Moeller-Trumbore (Listing 4.2) against leaf-ordered triangle k: (t, u, v); t = inf on a miss.

    Watertight by a conservative edge test: u, v and 1 - u - v may be as low as minus their
    float32 rounding bound, EDGE_ULPS * 2^-24 * |s|_1 * |e|_1 / |det| (u's error grows with the
    ray's distance over the triangle's size). Plain 0 <= u, v, u + v <= 1 lets about one in ten
    rays aimed exactly at a shared edge slip between the two triangles (tests/test_numerics.py);
    with the bound none do, and a ray within the bound of an edge hits both, at the same t.
    """
    e1x, e1y, e1z = tr[k, 4], tr[k, 5], tr[k, 6]
    e2x, e2y, e2z = tr[k, 8], tr[k, 9], tr[k, 10]
    qx = dy * e2z - dz * e2y
    qy = dz * e2x - dx * e2z
    qz = dx * e2y - dy * e2x
    a = e1x * qx + e1y * qy + e1z * qz
    if a == 0:
        return INF, F32(0), F32(0)
    f = np.float32(1.0) / a
    sx, sy, sz = ox - tr[k, 0], oy - tr[k, 1], oz - tr[k, 2]
    g = EDGE_TOL * (abs(sx) + abs(sy) + abs(sz)) * abs(f)
    tol_u = g * (abs(e2x) + abs(e2y) + abs(e2z))
    u = f * (sx * qx + sy * qy + sz * qz)
    if u < -tol_u or u > F32(1.0) + tol_u:
        return INF, F32(0), F32(0)
    tol_v = g * (abs(e1x) + abs(e1y) + abs(e1z))
    rx = sy * e1z - sz * e1y
    ry = sz * e1x - sx * e1z
    rz = sx * e1y - sy * e1x
    v = f * (dx * rx + dy * ry + dz * rz)
    if v < -tol_v or u + v > F32(1.0) + (tol_u + tol_v):
        return INF, F32(0), F32(0)
    t = f * (e2x * rx + e2y * ry + e2z * rz)
    return t, u, v


@nb.njit(cache=True)
def _trace_one(nf, ni, tr, ox, oy, oz, dx, dy, dz, tmax, any_hit, stack, stack_t):
    """Returns (t, leaf slot, u, v, nodes visited, triangles tested); slot -1 on a miss."""
    ix, iy, iz = _inv(dx), _inv(dy), _inv(dz)
    best_t, best_k, bu, bv = tmax, -1, F32(0), F32(0)
    visited, tested = 0, 0
    if _slab(nf, 0, ox, oy, oz, ix, iy, iz, tmax) == INF:
        return INF, -1, bu, bv, 1, 0
    node = 0
    sp = 0
    while True:
        visited += 1
        cnt = ni[node, 7]
        if cnt > 0:
            first = ni[node, 3]
            for k in range(first, first + cnt):
                tested += 1
                t, u, v = _mt(tr, k, ox, oy, oz, dx, dy, dz)
                if t > 0 and t < best_t:
                    best_t, best_k, bu, bv = t, k, u, v
                    if any_hit:
                        return best_t, best_k, bu, bv, visited, tested
            node = -1
        else:
            l = ni[node, 3]
            tl = _slab(nf, l, ox, oy, oz, ix, iy, iz, best_t)
            tr_ = _slab(nf, l + 1, ox, oy, oz, ix, iy, iz, best_t)
            if tl <= tr_:
                if tr_ != INF:
                    stack[sp], stack_t[sp] = l + 1, tr_
                    sp += 1
                node = l if tl != INF else -1
            else:
                if tl != INF:
                    stack[sp], stack_t[sp] = l, tl
                    sp += 1
                node = l + 1
        while node < 0:
            if sp == 0:
                if best_k < 0:
                    return INF, -1, bu, bv, visited, tested
                return best_t, best_k, bu, bv, visited, tested
            sp -= 1
            if stack_t[sp] < best_t:  # skip subtrees entered beyond the closest hit
                node = stack[sp]


@serialised
@nb.njit(parallel=True, cache=True)
def _trace_many(nf, ni, tr, o, d, tmax, any_hit, t_out, k_out, u_out, v_out, nv_out, nt_out):
    n = o.shape[0]
    chunk = 256
    for c in nb.prange((n + chunk - 1) // chunk):
        stack = np.empty(STACK_SIZE, np.int32)
        stack_t = np.empty(STACK_SIZE, np.float32)
        for i in range(c * chunk, min(n, (c + 1) * chunk)):
            t, k, u, v, nv, nt = _trace_one(nf, ni, tr, o[i, 0], o[i, 1], o[i, 2], d[i, 0], d[i, 1], d[i, 2],
                                            tmax[i], any_hit, stack, stack_t)
            t_out[i], k_out[i], u_out[i], v_out[i], nv_out[i], nt_out[i] = t, k, u, v, nv, nt


@nb.njit(inline="always", cache=True)
def _pixel(nf, ni, tr, ox, oy, oz, dx, dy, dz, light, eps, stack, stack_t):
    """One pixel of the frame: primary ray, Lambert, one shadow ray; mirrors rtbench.shading
    exactly. Returns (lit: N.L where lit, else 0; hit; shadow ray traced; nodes; tris)."""
    t, k, u, v, nv, nt = _trace_one(nf, ni, tr, ox, oy, oz, dx, dy, dz, INF, False, stack, stack_t)
    if k < 0:
        return F32(0.0), False, False, nv, nt  # a miss
    sox, soy, soz, lx, ly, lz, dist, ndl = shade_hit(tr[k, 4], tr[k, 5], tr[k, 6], tr[k, 8], tr[k, 9], tr[k, 10],
                                                     ox, oy, oz, dx, dy, dz, t, light, eps)
    lit = F32(0.0)
    shadow = False
    if ndl > 0:
        shadow = True
        st, sk, su, sv, snv, snt = _trace_one(nf, ni, tr, sox, soy, soz, lx, ly, lz, dist, True, stack, stack_t)
        nv += snv
        nt += snt
        if sk < 0:
            lit = ndl
    return lit, True, shadow, nv, nt


@serialised
@nb.njit(parallel=True, cache=True)
def _render(nf, ni, tr, o, d, light, eps, albedo, ambient, bg, img, heat):
    """The fused frame, a _pixel_u8 per ray into img (uint8, as rtbench.core.shading.to_uint8)."""
    n = o.shape[0]
    chunk = 256
    for c in nb.prange((n + chunk - 1) // chunk):
        stack = np.empty(STACK_SIZE, np.int32)
        stack_t = np.empty(STACK_SIZE, np.float32)
        for i in range(c * chunk, min(n, (c + 1) * chunk)):
            cls, shadow, nv, nt = _pixel_u8(nf, ni, tr, o, d, i, light, eps, albedo, ambient, bg, img, i,
                                            stack, stack_t)
            heat[i, 0], heat[i, 1], heat[i, 2], heat[i, 3] = nv, nt, int(cls > 0), int(shadow)


@nb.njit(inline="always", cache=True)
def _pixel_u8(nf, ni, tr, o, d, i, light, eps, albedo, ambient, bg, out, j, stack, stack_t):
    """_pixel for ray i, quantised as rtbench.core.shading.to_uint8, into out[j]; returns (class,
    shadow ray, nodes, tris): class 0 miss, 1 hit in shadow or facing away, 2 lit (fast.cu's
    refine_coarse)."""
    lit, hit, shadow, nv, nt = _pixel(nf, ni, tr, o[i, 0], o[i, 1], o[i, 2], d[i, 0], d[i, 1], d[i, 2],
                                      light, eps, stack, stack_t)
    _store_u8(lit, hit, ambient, albedo, bg, out, j)
    if not hit:
        return 0, shadow, nv, nt
    return (2 if lit > 0 else 1), shadow, nv, nt


@nb.njit(inline="always", cache=True)
def _store_u8(lit, hit, ambient, albedo, bg, out, j):
    """A pixel's colour, quantised as rtbench.core.shading.to_uint8, into out[j]."""
    s = ambient + (F32(1.0) - ambient) * lit
    for ch in range(3):
        c = min(max(s * albedo[ch], F32(0.0)), F32(1.0)) if hit else bg[ch]
        out[j, ch] = np.uint8(c * F32(255) + F32(0.5))


@serialised
@nb.njit(parallel=True, cache=True)
def _render_view(nf, ni, tr, pos, c, xd, yd, x_scale, y_scale, width, height, light, eps, albedo, ambient, bg,
                 img):
    """The live view's frame (rtbench.view): _render's image, each ray made in place with
    rtbench.core.camera._rays's arithmetic and no counters, so no ray or counter arrays go
    through memory (on a 2-core machine they were a quarter of the frame's wall time)."""
    fw, fh = np.float32(width), np.float32(height)
    half = np.float32(0.5)
    for y in nb.prange(height):
        stack = np.empty(STACK_SIZE, np.int32)
        stack_t = np.empty(STACK_SIZE, np.float32)
        sy = ((np.float32(y) + half) / fh) * y_scale
        for x in range(width):
            sx = ((np.float32(x) + half) / fw) * x_scale
            dx = (c[0] + xd[0] * sx) + yd[0] * sy
            dy = (c[1] + xd[1] * sx) + yd[1] * sy
            dz = (c[2] + xd[2] * sx) + yd[2] * sy
            n = np.sqrt((dx * dx + dy * dy) + dz * dz)
            lit, hit, shadow, nv, nt = _pixel(nf, ni, tr, pos[0], pos[1], pos[2], dx / n, dy / n, dz / n,
                                              light, eps, stack, stack_t)
            _store_u8(lit, hit, ambient, albedo, bg, img, y * width + x)


@serialised
@nb.njit(parallel=True, cache=True)
def _refine(nf, ni, tr, o, d, light, eps, albedo, ambient, bg, width, height, step, tol, img, counts):
    """Coarse to fine as fast.cu's refine_coarse + refine_fine: every STEP-th pixel traced, then
    each pixel of a cell whose corners share their class and lie within TOL (every channel)
    interpolated bilinearly in float32 (rtbench.core.refine.fill_pixel), every other pixel traced.
    counts[y]: (primary, shadow) rays of row y's pass-2 work; returned: the coarse pass's (primary, shadow) rays, the cells
    and how many of them were refined (0 and 0 at step 1, as rtbench.core.refine)."""
    gw, gh = (width - 2 + step) // step + 1, (height - 2 + step) // step + 1
    grid = np.empty((gw * gh, 3), np.uint8)
    cls = np.empty(gw * gh, np.uint8)
    gshadow = np.zeros(gw * gh, np.int32)
    for g in nb.prange(gw * gh):
        stack = np.empty(STACK_SIZE, np.int32)
        stack_t = np.empty(STACK_SIZE, np.float32)
        x, y = min((g % gw) * step, width - 1), min((g // gw) * step, height - 1)
        c, sh, _, _ = _pixel_u8(nf, ni, tr, o, d, y * width + x, light, eps, albedo, ambient, bg, grid, g, stack,
                                 stack_t)
        cls[g] = c
        gshadow[g] = int(sh)
    n_cells = (gw - 1) * (gh - 1) if step > 1 and gw >= 2 and gh >= 2 else 0
    rough = np.zeros(n_cells, np.int32)
    for c in nb.prange(n_cells):
        rough[c] = 0 if _smooth(grid, cls, (c // (gw - 1)) * gw + c % (gw - 1), gw, tol) else 1
    for y in nb.prange(height):
        stack = np.empty(STACK_SIZE, np.int32)
        stack_t = np.empty(STACK_SIZE, np.float32)
        n_primary = 0
        n_shadow = 0
        for x in range(width):
            pix = y * width + x
            if step == 1:  # every pixel is a grid pixel, traced in the coarse pass
                img[pix, 0], img[pix, 1], img[pix, 2] = grid[pix, 0], grid[pix, 1], grid[pix, 2]
                done = True
            else:
                done = fill_pixel(grid, cls, x, y, width, height, step, gw, gh, tol, img, pix)
            if not done:
                c, sh, _, _ = _pixel_u8(nf, ni, tr, o, d, pix, light, eps, albedo, ambient, bg, img, pix, stack, stack_t)
                n_primary += 1
                n_shadow += int(sh)
        counts[y, 0], counts[y, 1] = n_primary, n_shadow
    return gw * gh, gshadow.sum(), n_cells, rough.sum()


class NumbaBackend(Backend):
    name = "numba"
    kind = "cpu"
    requires = ("numba",)
    split_rows = True
    counts = True
    native_refine = True

    def describe(self):
        return {"numba": version("numba"), "threads": nb.get_num_threads(), "cores": os.cpu_count()}

    def prepare(self, scene, bvh=None, builder="binned"):
        if bvh is None:
            bvh = bvhmod.build(scene, builder)
        nf, ni = bvh.views()
        return Prepared(scene, (nf, ni, bvh.tri_array(), bvh.tri_order),
                        {"build_ms": bvh.build_s * 1e3, "upload_ms": 0.0}, bvh.stats)

    def _run(self, prep, origins, dirs, tmax, any_hit):
        nf, ni, tr, order = prep.data
        o = np.ascontiguousarray(origins, F32)
        d = np.ascontiguousarray(dirs, F32)
        n = len(o)
        tm_ = np.full(n, np.inf, F32) if tmax is None else np.array(np.broadcast_to(tmax, (n,)), F32)
        t = np.empty(n, F32)
        k = np.empty(n, np.int32)
        u = np.empty(n, F32)
        v = np.empty(n, F32)
        nv = np.empty(n, np.int32)
        nt = np.empty(n, np.int32)
        with Timer() as tm:
            _trace_many(nf, ni, tr, o, d, tm_, any_hit, t, k, u, v, nv, nt)
        tri = np.where(k >= 0, order[np.maximum(k, 0)], -1).astype(np.int32)
        return Hits(t, tri, u, v, nv, nt, trace_ms=tm.ms)

    def trace(self, prep, origins, dirs, tmax=None):
        return self._run(prep, origins, dirs, tmax, False)

    def occluded(self, prep, origins, dirs, tmax):
        return self._run(prep, origins, dirs, tmax, True).tri >= 0

    def render_view(self, prep, camera, width, height):
        """render()'s image from one kernel that makes its rays in place and counts nothing
        (_render_view): (image, wall ms of the kernel)."""
        width, height = check_resolution(width, height)
        nf, ni, tr, _ = prep.data
        scene = prep.scene
        img = np.empty((width * height, 3), np.uint8)
        a = lambda v: np.array(v, F32)  # noqa: E731
        with Timer() as tk:
            _render_view(nf, ni, tr, a(camera.position), a(camera.direction), a(camera.x_direction),
                         a(camera.y_direction), F32(camera.x_scale), F32(camera.y_scale), width, height,
                         a(camera.light), F32(scene.ray_epsilon), a(scene.color), F32(AMBIENT), a(BACKGROUND), img)
        return img.reshape(height, width, 3), tk.ms

    def render(self, prep, camera, width, height, rows=None):
        width, height = check_resolution(width, height)
        y0, y1 = rows or (0, height)
        nf, ni, tr, _ = prep.data
        scene = prep.scene
        with Timer() as total:
            o, d = camera.rays(width, height)
            o, d = o[y0 * width:y1 * width], d[y0 * width:y1 * width]
            img = np.empty((len(o), 3), np.uint8)
            heat = np.empty((len(o), 4), np.int32)  # nodes visited, tris tested, hit, shadow ray
            with Timer() as tk:
                _render(nf, ni, tr, o, d, np.array(camera.light, F32), F32(scene.ray_epsilon),
                        np.array(scene.color, F32), F32(AMBIENT), np.array(BACKGROUND, F32), img, heat)
            out = img.reshape(y1 - y0, width, 3)
        sums = heat.sum(axis=0, dtype=np.int64)
        return Frame(out, rays=len(o) + int(sums[3]), timings={"frame_ms": tk.ms, "end_to_end_ms": total.ms},
                     counters={"nodes_visited": int(sums[0]), "tris_tested": int(sums[1]),
                               "hits": int(sums[2]), "shadow_rays": int(sums[3])},
                     heat=(heat[:, 0] + heat[:, 1]).reshape(y1 - y0, width))

    def render_refined(self, prep, camera, width, height, step: int = 4, tol: int = 12) -> dict:
        """Coarse to fine in one parallel kernel (_refine, fast.cu's two passes on the CPU): the
        rtbench.core.refine.render_refined dict, frame_ms the kernel's time (as render()'s frame_ms)."""
        width, height = check_resolution(width, height)
        step = check_step(width, height, step)
        nf, ni, tr, _ = prep.data
        scene = prep.scene
        with Timer() as total:
            o, d = camera.rays(width, height)
            img = np.empty((width * height, 3), np.uint8)
            counts = np.empty((height, 2), np.int64)
            with Timer() as tk:
                n_coarse, n_coarse_shadow, cells, refined = _refine(
                    nf, ni, tr, o, d, np.array(camera.light, F32), F32(scene.ray_epsilon), np.array(scene.color, F32),
                    F32(AMBIENT), np.array(BACKGROUND, F32), width, height, step, tol, img, counts)
        fine = counts.sum(axis=0)
        return {"image": img.reshape(height, width, 3), "primary_rays": int(n_coarse + fine[0]),
                "shadow_rays": int(n_coarse_shadow + fine[1]), "refined_cells": int(refined), "cells": int(cells),
                "frame_ms": tk.ms, "wall_ms": total.ms}
