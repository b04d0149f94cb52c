"""Chapter 2's shading, once: Lambert N.L and one hard shadow ray per hit.

Backends with their own fused kernels (numba, CUDA) mirror these steps exactly:
  n    = normalize(cross(e1, e2)), flipped to face the ray
  p    = o + t d
  L    = light - p, dist = |L|, L /= dist
  ndl  = n . L; a shadow ray leaves p + eps n towards the light (tmax = dist) only when ndl > 0
  rgb  = albedo * (AMBIENT + (1 - AMBIENT) * ndl * visible); misses get BACKGROUND

Two forms of the host pipeline's steps (every backend without a fused frame: trace, then
``shadow_rays``, occluded, ``compose``): ``*_numpy``, the definition, readable; and the parallel
numba kernels that ``shadow_rays``/``compose`` run, the same float32 operations in the same order
(numpy sums three floats left to right), so their output is bit for bit the numpy one
(tests/test_shading.py). Numpy's temporaries cost more than the rays on a CPU: 40+ ms of a
1024x768 frame whose Embree tracing takes 30.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from .camera import AMBIENT, BACKGROUND
from .parallel import serialised

F32 = np.float32
_CHUNK = 4096  # rays per parallel task of the kernels


def shadow_rays_numpy(tris: np.ndarray, light, eps: float, o, d, t, tri):
    """From closest hits (t, tri; tri < 0 = miss): shadow rays for the lit hits, and N.L.
    Returns (index of the primary ray, origins, directions, tmax, ndl) for those rays."""
    hit = np.flatnonzero(tri >= 0)
    tv = tris[tri[hit]]
    e1 = tv[:, 1] - tv[:, 0]
    e2 = tv[:, 2] - tv[:, 0]
    n = np.cross(e1, e2).astype(F32)
    n /= np.sqrt((n * n).sum(axis=1, dtype=F32))[:, None]
    dh = d[hit]
    flip = (n * dh).sum(axis=1) > 0
    n[flip] = -n[flip]
    p = o[hit] + t[hit, None] * dh
    L = np.asarray(light, F32)[None, :] - p
    dist = np.sqrt((L * L).sum(axis=1, dtype=F32))
    L /= dist[:, None]
    ndl = (n * L).sum(axis=1, dtype=F32)
    lit = ndl > 0
    so = (p + F32(eps) * n)[lit]
    return hit[lit], np.ascontiguousarray(so, F32), np.ascontiguousarray(L[lit], F32), dist[lit].astype(F32), ndl[lit]


def compose_numpy(n_rays: int, width: int, height: int, albedo, tri, lit_idx, ndl, occluded) -> np.ndarray:
    """The image from the hit mask, the lit rays' N.L and their shadow results."""
    intensity = np.zeros(n_rays, F32)
    intensity[lit_idx] = np.where(occluded, F32(0), ndl)
    shade = F32(AMBIENT) + F32(1 - AMBIENT) * intensity
    rgb = shade[:, None] * np.asarray(albedo, F32)[None, :]
    rgb[tri < 0] = np.asarray(BACKGROUND, F32)
    return to_uint8(rgb).reshape(-1, width, 3)


@nb.njit(inline="always", cache=True)
def shade_hit(e1x, e1y, e1z, e2x, e2y, e2z, ox, oy, oz, dx, dy, dz, t, light, eps):
    """The steps above for one hit, in float32 and numpy's order (the one scalar form: the host
    kernels here and numba's fused frame). Returns the shadow ray's origin p + eps n, its unit
    direction L, its tmax |light - p| and N.L."""
    nx = e1y * e2z - e1z * e2y
    ny = e1z * e2x - e1x * e2z
    nz = e1x * e2y - e1y * e2x
    ln = np.sqrt((nx * nx + ny * ny) + nz * nz)
    nx, ny, nz = nx / ln, ny / ln, nz / ln
    if (nx * dx + ny * dy) + nz * dz > 0:
        nx, ny, nz = -nx, -ny, -nz
    px, py, pz = ox + t * dx, oy + t * dy, oz + t * dz
    lx, ly, lz = light[0] - px, light[1] - py, light[2] - pz
    dist = np.sqrt((lx * lx + ly * ly) + lz * lz)
    lx, ly, lz = lx / dist, ly / dist, lz / dist
    ndl = (nx * lx + ny * ly) + nz * lz
    return px + eps * nx, py + eps * ny, pz + eps * nz, lx, ly, lz, dist, ndl


@nb.njit(inline="always", cache=True)
def _shade_one(tris, light, eps, o, d, t, k, i, out):
    """shade_hit for hit ray i on triangle k (corners in tris); out[:] = so, L, dist, ndl."""
    ax, ay, az = tris[k, 0, 0], tris[k, 0, 1], tris[k, 0, 2]
    r = shade_hit(tris[k, 1, 0] - ax, tris[k, 1, 1] - ay, tris[k, 1, 2] - az,
                  tris[k, 2, 0] - ax, tris[k, 2, 1] - ay, tris[k, 2, 2] - az,
                  o[i, 0], o[i, 1], o[i, 2], d[i, 0], d[i, 1], d[i, 2], t[i], light, eps)
    for q in range(8):
        out[q] = r[q]


@serialised
@nb.njit(parallel=True, cache=True)
def _shadow_count(tris, light, eps, o, d, t, tri, counts):
    """Pass 1: the lit hits of each chunk of rays."""
    n = tri.shape[0]
    for c in nb.prange(counts.shape[0]):
        out = np.empty(8, np.float32)
        m = 0
        for i in range(c * _CHUNK, min(n, (c + 1) * _CHUNK)):
            if tri[i] >= 0:
                _shade_one(tris, light, eps, o, d, t, tri[i], i, out)
                if out[7] > 0:
                    m += 1
        counts[c] = m


@serialised
@nb.njit(parallel=True, cache=True)
def _shadow_write(tris, light, eps, o, d, t, tri, starts, idx, so, sd, st, ndl):
    """Pass 2: each chunk's lit hits written from its start, in ray order (as flatnonzero)."""
    n = tri.shape[0]
    for c in nb.prange(starts.shape[0]):
        out = np.empty(8, np.float32)
        j = starts[c]
        for i in range(c * _CHUNK, min(n, (c + 1) * _CHUNK)):
            if tri[i] >= 0:
                _shade_one(tris, light, eps, o, d, t, tri[i], i, out)
                if out[7] > 0:
                    idx[j] = i
                    so[j, 0], so[j, 1], so[j, 2] = out[0], out[1], out[2]
                    sd[j, 0], sd[j, 1], sd[j, 2] = out[3], out[4], out[5]
                    st[j], ndl[j] = out[6], out[7]
                    j += 1


def shadow_rays(tris: np.ndarray, light, eps: float, o, d, t, tri):
    """shadow_rays_numpy, computed by two parallel passes (count, then write in place)."""
    tris = np.ascontiguousarray(tris, F32)
    o, d = np.ascontiguousarray(o, F32), np.ascontiguousarray(d, F32)
    t, tri = np.ascontiguousarray(t, F32), np.ascontiguousarray(tri, np.int32)
    args = (tris, np.asarray(light, F32), F32(eps), o, d, t, tri)
    counts = np.empty(-(-len(tri) // _CHUNK), np.int64)
    _shadow_count(*args, counts)
    starts = np.concatenate(([0], np.cumsum(counts)[:-1])).astype(np.int64)
    m = int(counts.sum())
    idx = np.empty(m, np.intp)
    so, sd = np.empty((m, 3), F32), np.empty((m, 3), F32)
    st, ndl = np.empty(m, F32), np.empty(m, F32)
    _shadow_write(*args, starts, idx, so, sd, st, ndl)
    return idx, so, sd, st, ndl


@serialised
@nb.njit(parallel=True, cache=True)
def _compose(tri, lit_idx, ndl, occluded, albedo, bg, ambient, diffuse, rgb):
    n = tri.shape[0]
    inten = np.zeros(n, np.float32)
    for j in nb.prange(lit_idx.shape[0]):
        inten[lit_idx[j]] = np.float32(0) if occluded[j] else ndl[j]
    for i in nb.prange(n):
        s = ambient + diffuse * inten[i]
        for ch in range(3):
            v = s * albedo[ch] if tri[i] >= 0 else bg[ch]
            rgb[i, ch] = np.uint8(min(max(v, np.float32(0)), np.float32(1)) * np.float32(255) + np.float32(0.5))


def compose(n_rays: int, width: int, height: int, albedo, tri, lit_idx, ndl, occluded) -> np.ndarray:
    """compose_numpy, in one parallel kernel."""
    rgb = np.empty((n_rays, 3), np.uint8)
    _compose(np.ascontiguousarray(tri, np.int32), np.ascontiguousarray(lit_idx, np.intp),
             np.ascontiguousarray(ndl, F32), np.ascontiguousarray(occluded, np.bool_), np.asarray(albedo, F32),
             np.asarray(BACKGROUND, F32), F32(AMBIENT), F32(1 - AMBIENT), rgb)
    return rgb.reshape(-1, width, 3)


def to_uint8(rgb: np.ndarray) -> np.ndarray:
    return (np.clip(rgb, 0, 1) * F32(255) + F32(0.5)).astype(np.uint8)


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    """PSNR in dB between two uint8 images; identical images give +inf."""
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float("inf") if mse == 0 else float(10 * np.log10(255.0**2 / mse))
