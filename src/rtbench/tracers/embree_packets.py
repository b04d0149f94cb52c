"""Embree's packet API driven from numba: rays packed into RTCRayHitK / RTCRayK structs inside a
parallel kernel and traced with rtcIntersectK / rtcOccludedK, K = 4, 8 or 16, no Python per packet.

The library's functions are called by address (an LLVM indirect call built by ``_call4``), so the
kernels carry no ctypes object and numba can cache them. Each worker thread owns one packet buffer,
64-byte aligned as Embree requires, and takes groups of packets (an image's row of tiles) interleaved
with the other workers' (numba's workqueue splits a prange statically: interleaving balances a
frame whose cost sits in a few image rows).

Layout of RTCRayHitK (Embree 4's rtcore_ray.h), in 4-byte words, K lanes each: ray = org_x org_y
org_z tnear dir_x dir_y dir_z time tfar mask id flags (words 0..12K), then hit = Ng_x Ng_y Ng_z u v
primID geomID instID[1] (instPrimID[1] where the library has instance arrays; allocated, not read).
RTCRayK alone is the ray part. Valid masks are int32, -1 active, 0 not.
"""

from __future__ import annotations

import numba as nb
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from rtbench.core.camera import pixel_dir, pixel_offset
from rtbench.core.parallel import serialised
from rtbench.core.shading import shade_hit

F32 = np.float32
INVALID = -1  # RTC_INVALID_GEOMETRY_ID as int32
NO_TMAX = np.float32(1e37)  # embreex's tfar when given no distances: both paths trace the same rays
# word offsets of the fields, in units of K
ORG_X, ORG_Y, ORG_Z, TNEAR, DIR_X, DIR_Y, DIR_Z, TIME, TFAR, MASK, ID, FLAGS = range(12)
NG_X, NG_Y, NG_Z, U, V, PRIM_ID, GEOM_ID, INST_ID, INST_PRIM_ID = range(12, 21)
WORDS = 21  # RTCRayHitK with room for instPrimID
# Packets a worker takes at once: a whole row of tiles of an image (its rays' results and pixels
# then share no cache line with another worker's but at the row's ends), else GROUP consecutive.
GROUP = 64
TILES = {16: (4, 4), 8: (4, 2), 4: (2, 2)}  # K -> packet tile (width, height) in pixels


@intrinsic
def _call4(typingctx, fn, a, b, c, d):
    """fn(a, b, c, d) for a C function ``void fn(void*, void*, void*, void*)`` at address fn."""
    if not all(isinstance(x, types.Integer) for x in (fn, a, b, c, d)):
        return None

    def codegen(context, builder, sig, args):
        vp = ir.IntType(8).as_pointer()
        fnty = ir.FunctionType(ir.VoidType(), [vp] * 4)
        f = builder.inttoptr(args[0], fnty.as_pointer())
        builder.call(f, [builder.inttoptr(x, vp) for x in args[1:]])
        return context.get_dummy_value()

    return types.void(fn, a, b, c, d), codegen


@intrinsic
def _address(typingctx, arr):
    """The address of an array's data (arr.ctypes.data would make the kernel uncacheable)."""
    if not isinstance(arr, types.Array):
        return None

    def codegen(context, builder, sig, args):
        a = context.make_array(sig.args[0])(context, builder, value=args[0])
        return builder.ptrtoint(a.data, ir.IntType(64))

    return types.uint64(arr), codegen


@nb.njit(inline="always", cache=True)
def _buffer():
    """One aligned packet buffer: (int32 words, float32 view of them, offset of the valid mask,
    offset of the struct; both 64-byte aligned), and their addresses."""
    raw = np.zeros(16 + 16 + 16 * WORDS, np.int32)
    base = _address(raw)
    off = ((64 - base % 64) % 64) // 4
    return raw, raw.view(np.float32), off, off + 16, base + off * 4, base + (off + 16) * 4


@nb.njit(inline="always", cache=True)
def _constants(raw, f, orh, K):
    """The fields Embree never writes, set once per buffer: tnear 0, time 0, mask all, id, flags 0."""
    for lane in range(K):
        f[orh + TNEAR * K + lane] = 0
        f[orh + TIME * K + lane] = 0
        raw[orh + MASK * K + lane] = -1
        raw[orh + ID * K + lane] = lane
        raw[orh + FLAGS * K + lane] = 0


@nb.njit(inline="always", cache=True)
def _pack(raw, f, orh, ov, lane, K, o, d, tmax, i, closest):
    """Ray i into the packet's lane (tmax of length 1: the same for every ray)."""
    raw[ov + lane] = -1
    f[orh + ORG_X * K + lane] = o[i, 0]
    f[orh + ORG_Y * K + lane] = o[i, 1]
    f[orh + ORG_Z * K + lane] = o[i, 2]
    f[orh + DIR_X * K + lane] = d[i, 0]
    f[orh + DIR_Y * K + lane] = d[i, 1]
    f[orh + DIR_Z * K + lane] = d[i, 2]
    f[orh + TFAR * K + lane] = tmax[i] if tmax.shape[0] > 1 else tmax[0]
    if closest:
        raw[orh + GEOM_ID * K + lane] = INVALID
        raw[orh + PRIM_ID * K + lane] = INVALID
        raw[orh + INST_ID * K + lane] = INVALID


@nb.njit(inline="always", cache=True)
def _unpack_hit(raw, f, orh, lane, K, i, t_out, tri_out, u_out, v_out):
    k = raw[orh + PRIM_ID * K + lane]
    if raw[orh + GEOM_ID * K + lane] == INVALID:
        k = -1
    tri_out[i] = k
    if k >= 0:
        t_out[i] = f[orh + TFAR * K + lane]
        u_out[i] = f[orh + U * K + lane]
        v_out[i] = f[orh + V * K + lane]
    else:  # Embree leaves a miss's hit untouched
        t_out[i] = np.inf
        u_out[i] = 0
        v_out[i] = 0


@nb.njit(inline="always", cache=True)
def _packets(n, K, tw, th, width):
    """Packets of n rays: K consecutive rays each when width == 0, else one tw x th tile each of
    the row-major image (width x n // width) they are, tiles row by row."""
    if width == 0:
        return (n + K - 1) // K
    return ((width + tw - 1) // tw) * ((n // width + th - 1) // th)


@nb.njit(inline="always", cache=True)
def _lanes(p, n, K, tw, th, width, idx):
    """idx[lane] = the ray of packet p's lane, or -1 where the packet runs past the rays."""
    if width == 0:
        for lane in range(K):
            i = p * K + lane
            idx[lane] = i if i < n else -1
        return
    height = n // width
    tiles_x = (width + tw - 1) // tw
    y0 = (p // tiles_x) * th
    x0 = (p - (p // tiles_x) * tiles_x) * tw
    lane = 0
    for y in range(y0, y0 + th):
        for x in range(x0, x0 + tw):
            idx[lane] = y * width + x if x < width and y < height else -1
            lane += 1


@serialised
@nb.njit(parallel=True, cache=True)
def intersect(fn, scene, args, K, tw, th, width, o, d, tmax, t_out, tri_out, u_out, v_out, workers):
    """Closest hits of rays (o, d, tmax) through fn = rtcIntersectK; misses t = inf, tri = -1.
    width > 0: the rays are a row-major image of that width, packed in tw x th tiles."""
    n = o.shape[0]
    npk = _packets(n, K, tw, th, width)
    gsize = (width + tw - 1) // tw if width > 0 else GROUP
    ngroups = (npk + gsize - 1) // gsize
    nw = min(workers, max(ngroups, 1))
    for w in nb.prange(nw):
        raw, f, ov, orh, pv, prh = _buffer()
        _constants(raw, f, orh, K)
        idx = np.empty(16, np.int64)
        for g in range(w, ngroups, nw):
            for p in range(g * gsize, min(npk, (g + 1) * gsize)):
                _lanes(p, n, K, tw, th, width, idx)
                for lane in range(K):
                    if idx[lane] < 0:
                        raw[ov + lane] = 0
                    else:
                        _pack(raw, f, orh, ov, lane, K, o, d, tmax, idx[lane], True)
                _call4(fn, pv, scene, prh, args)
                for lane in range(K):
                    if idx[lane] >= 0:
                        _unpack_hit(raw, f, orh, lane, K, idx[lane], t_out, tri_out, u_out, v_out)


@serialised
@nb.njit(parallel=True, cache=True)
def occluded(fn, scene, args, K, o, d, tmax, out, workers):
    """Any hit within (0, tmax) of each ray, through fn = rtcOccludedK, K consecutive rays a packet
    (Embree marks an occluded ray by tfar = -inf)."""
    n = o.shape[0]
    npk = (n + K - 1) // K
    ngroups = (npk + GROUP - 1) // GROUP
    nw = min(workers, max(ngroups, 1))
    for w in nb.prange(nw):
        raw, f, ov, orh, pv, prh = _buffer()
        _constants(raw, f, orh, K)
        for g in range(w, ngroups, nw):
            for p in range(g * GROUP, min(npk, (g + 1) * GROUP)):
                for lane in range(K):
                    if p * K + lane < n:
                        _pack(raw, f, orh, ov, lane, K, o, d, tmax, p * K + lane, False)
                    else:
                        raw[ov + lane] = 0
                _call4(fn, pv, scene, prh, args)
                for lane in range(K):
                    if p * K + lane < n:
                        out[p * K + lane] = f[orh + TFAR * K + lane] < 0


@serialised
@nb.njit(parallel=True, cache=True)
def render(fi, fo, scene, args, K, tw, th, width, height, y0, y1, pos, c, xd, yd, x_scale, y_scale, tris, light, eps,
           albedo, bg, ambient, diffuse, img, stats, workers):
    """The frame's rows y0..y1 in one kernel, a tw x th tile a packet: the camera's rays made in
    place (rtbench.core.camera.pixel_offset, pixel_dir; a loop over the lanes that LLVM makes
    SIMD), rtcIntersectK through fi, Lambert and the shadow ray of each lit hit
    (rtbench.core.shading.shade_hit), those rays as one packet through fo = rtcOccludedK, the
    pixels as rtbench.core.shading.compose: the host pipeline's image, bit for bit, without its
    arrays. stats[w] = (hits, shadow rays) of worker w."""
    fw, fh = np.float32(width), np.float32(height)
    cc, xx, yy = (c[0], c[1], c[2]), (xd[0], xd[1], xd[2]), (yd[0], yd[1], yd[2])  # scalars: no aliasing
    band = y1 - y0
    tiles_x = (width + tw - 1) // tw
    npk = tiles_x * ((band + th - 1) // th)
    ngroups = (band + th - 1) // th  # a row of tiles each
    nw = min(workers, max(ngroups, 1))
    bg8 = np.empty(3, np.uint8)
    for ch in range(3):
        bg8[ch] = _u8(bg[ch])
    for w in nb.prange(nw):
        raw, f, ov, orh, pv, prh = _buffer()
        sraw, sf, sov, sorh, spv, sprh = _buffer()
        _constants(raw, f, orh, K)
        _constants(sraw, sf, sorh, K)
        lx_ = np.empty(16, np.int64)  # a lane's pixel in its tile
        ly_ = np.empty(16, np.int64)
        ndl = np.empty(16, np.float32)
        for lane in range(K):
            lx_[lane], ly_[lane] = lane % tw, lane // tw
            f[orh + ORG_X * K + lane] = pos[0]  # every primary ray starts at the camera
            f[orh + ORG_Y * K + lane] = pos[1]
            f[orh + ORG_Z * K + lane] = pos[2]
        hits = 0
        shadows = 0
        for g in range(w, ngroups, nw):
            for p in range(g * tiles_x, (g + 1) * tiles_x):
                ty = p // tiles_x
                bx, by = (p - ty * tiles_x) * tw, y0 + ty * th
                for lane in range(K):  # branch-free: SIMD
                    dx, dy, dz = pixel_dir(cc, xx, yy, pixel_offset(bx + lx_[lane], fw, x_scale),
                                           pixel_offset(by + ly_[lane], fh, y_scale))
                    f[orh + DIR_X * K + lane] = dx
                    f[orh + DIR_Y * K + lane] = dy
                    f[orh + DIR_Z * K + lane] = dz
                    f[orh + TFAR * K + lane] = NO_TMAX
                    raw[orh + GEOM_ID * K + lane] = INVALID
                    raw[orh + PRIM_ID * K + lane] = INVALID
                    raw[orh + INST_ID * K + lane] = INVALID
                for lane in range(K):
                    raw[ov + lane] = -1 if bx + lx_[lane] < width and by + ly_[lane] < y1 else 0
                _call4(fi, pv, scene, prh, args)
                any_lit = False
                for lane in range(K):
                    ndl[lane] = -1  # a miss
                    sraw[sov + lane] = 0
                    if raw[ov + lane] == 0 or raw[orh + GEOM_ID * K + lane] == INVALID:
                        continue
                    hits += 1
                    k = raw[orh + PRIM_ID * K + lane]
                    ax, ay, az = tris[k, 0, 0], tris[k, 0, 1], tris[k, 0, 2]
                    sox, soy, soz, lx, ly, lz, dist, nl = shade_hit(
                        tris[k, 1, 0] - ax, tris[k, 1, 1] - ay, tris[k, 1, 2] - az,
                        tris[k, 2, 0] - ax, tris[k, 2, 1] - ay, tris[k, 2, 2] - az,
                        f[orh + ORG_X * K + lane], f[orh + ORG_Y * K + lane], f[orh + ORG_Z * K + lane],
                        f[orh + DIR_X * K + lane], f[orh + DIR_Y * K + lane], f[orh + DIR_Z * K + lane],
                        f[orh + TFAR * K + lane], light, eps)
                    ndl[lane] = nl if nl > 0 else np.float32(0)
                    if nl > 0:
                        any_lit = True
                        shadows += 1
                        sraw[sov + lane] = -1
                        sf[sorh + ORG_X * K + lane] = sox
                        sf[sorh + ORG_Y * K + lane] = soy
                        sf[sorh + ORG_Z * K + lane] = soz
                        sf[sorh + DIR_X * K + lane] = lx
                        sf[sorh + DIR_Y * K + lane] = ly
                        sf[sorh + DIR_Z * K + lane] = lz
                        sf[sorh + TFAR * K + lane] = dist
                if any_lit:
                    _call4(fo, spv, scene, sprh, args)
                for lane in range(K):
                    if raw[ov + lane] == 0:
                        continue
                    row, col = by + ly_[lane] - y0, bx + lx_[lane]
                    if ndl[lane] < 0:
                        img[row, col, 0], img[row, col, 1], img[row, col, 2] = bg8[0], bg8[1], bg8[2]
                        continue
                    inten = ndl[lane]
                    if sraw[sov + lane] == -1 and sf[sorh + TFAR * K + lane] < 0:
                        inten = np.float32(0)  # the light is blocked
                    s = ambient + diffuse * inten
                    for ch in range(3):
                        img[row, col, ch] = _u8(s * albedo[ch])
        stats[w, 0] = hits
        stats[w, 1] = shadows


@nb.njit(inline="always", cache=True)
def _u8(v):
    """rtbench.core.shading.to_uint8 of one channel."""
    return np.uint8(min(max(v, np.float32(0)), np.float32(1)) * np.float32(255) + np.float32(0.5))
