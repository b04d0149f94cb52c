"""Chapter 2's shading, once, in numpy: Lambert N.L and one hard shadow ray per hit.

Backends with their own fused kernels (numba, CUDA) mirror these steps exactly:
  n    = normalize(cross(e1, e2)), flipped to face the ray
  p    = o + t d
  L    = light - p, dist = |L|, L /= dist
  ndl  = n . L; a shadow ray leaves p + eps n towards the light (tmax = dist) only when ndl > 0
  rgb  = albedo * (AMBIENT + (1 - AMBIENT) * ndl * visible); misses get BACKGROUND
"""

from __future__ import annotations

import numpy as np

from .camera import AMBIENT, BACKGROUND

F32 = np.float32


def shadow_rays(tris: np.ndarray, light, eps: float, o, d, t, tri):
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


def compose(n_rays: int, width: int, height: int, albedo, tri, lit_idx, ndl, occluded) -> np.ndarray:
    """The image from the hit mask, the lit rays' N.L and their shadow results."""
    intensity = np.zeros(n_rays, F32)
    intensity[lit_idx] = np.where(occluded, F32(0), ndl)
    shade = F32(AMBIENT) + F32(1 - AMBIENT) * intensity
    rgb = shade[:, None] * np.asarray(albedo, F32)[None, :]
    rgb[tri < 0] = np.asarray(BACKGROUND, F32)
    return to_uint8(rgb).reshape(-1, width, 3)


def to_uint8(rgb: np.ndarray) -> np.ndarray:
    return (np.clip(rgb, 0, 1) * F32(255) + F32(0.5)).astype(np.uint8)


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    """PSNR in dB between two uint8 images; identical images give +inf."""
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float("inf") if mse == 0 else float(10 * np.log10(255.0**2 / mse))
