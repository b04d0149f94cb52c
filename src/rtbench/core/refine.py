"""Coarse to fine: the thesis's last idea (chapter 6: "first render the image at a low resolution,
then improve its quality with additional rays"), built on any backend's trace and occluded.

A coarse pass traces every STEP-th pixel of the full-resolution camera (the same rays as the full
frame, so a traced pixel is exactly the full render's pixel). Each STEP x STEP cell whose four
corners agree (all miss, or all hit with the same light/shadow state and colours within TOL) is
filled by bilinear interpolation; every other cell is traced in full. What it costs and what it
gives are measured against the backend's own full frame: rays traced, wall time, PSNR.
"""

from __future__ import annotations

import time

import numba as nb
import numpy as np

from . import shading
from .camera import check_resolution
from .errors import RtbenchError
from .parallel import serialised

TOL = 12  # largest corner-to-corner difference (0-255, any channel) a cell may interpolate over
STEPS = (2, 4, 8)
# compare_refined's `timing` column, in words
TIMING_NAMES = {"gpu": "GPU time", "cpu": "kernel time", "wall": "wall time, host pipeline"}


def _shade(backend, prep, scene, camera, o, d):
    """Colours (n, 3) uint8 and classes (0 miss, 1 hit in shadow or facing away, 2 lit) of rays."""
    h = backend.trace(prep, o, d)
    idx, so, sd, st, ndl = shading.shadow_rays(scene.triangles, camera.light, scene.ray_epsilon, o, d, h.t, h.tri)
    occ = backend.occluded(prep, so, sd, st) if len(so) else np.zeros(0, bool)
    rgb = shading.compose(len(o), 1, len(o), scene.color, h.tri, idx, ndl, occ).reshape(-1, 3)
    cls = (h.tri >= 0).astype(np.int8)
    lit = np.zeros(len(o), bool)
    lit[idx] = ~occ & (ndl > 0)
    cls[lit] = 2
    return rgb, cls, len(so)


# A warp of fast.cu's 8x16 blocks: 8 pixels by 4 rows (for the warp-chain columns).
WARP_TILE = (8, 4)


def grid_axes(width: int, height: int, step: int):
    """The coarse pass's pixel columns and rows: every STEP-th, and the last."""
    return np.unique(np.r_[0:width:step, width - 1]), np.unique(np.r_[0:height:step, height - 1])


def warp_chains(cost, tile=WARP_TILE):
    """Per warp tile of an (h, w) per-pixel cost: its longest pixel (a warp runs as long as that)."""
    h, w = cost.shape
    tw, th = tile
    pad = np.zeros((-(-h // th) * th, -(-w // tw) * tw), cost.dtype)
    pad[:h, :w] = cost
    return pad.reshape(pad.shape[0] // th, th, pad.shape[1] // tw, tw).max(axis=(1, 3))


def check_step(width: int, height: int, step: int) -> int:
    """The step a frame is refined with: STEP itself, or 1 (the full frame, every pixel traced once)
    for a frame one pixel wide or high, which has no cells to interpolate."""
    if step < 1:
        raise RtbenchError(f"coarse-to-fine step must be 1 or more, got {step}")
    return 1 if width < 2 or height < 2 else int(step)


def render_refined(backend, prep, camera, width: int, height: int, step: int = 4, tol: int = TOL) -> dict:
    """The coarse-to-fine frame: {'image', 'primary_rays', 'shadow_rays', 'wall_ms', ...}. A backend
    that declares ``native_refine`` (`cuda`'s kernels, `numba`'s parallel loop) does it in its own
    ``render_refined``; any other through its trace and occluded (host_refined)."""
    if backend.native_refine:
        return backend.render_refined(prep, camera, width, height, step, tol)
    return host_refined(backend, prep, camera, width, height, step, tol)


@nb.njit(inline="always", cache=True)
def fill_pixel(grid, cls, x, y, width, height, step, gw, gh, tol, img, pix):
    """Pass 2's colour step for pixel (x, y), as fast.cu's refine_fill in float32: a grid pixel
    copies its colour, a pixel of a smooth cell (corners of one class, every channel within TOL)
    is interpolated bilinearly; returns False for a pixel that must be traced. Shared by _fill
    and numba's native _refine."""
    if gw < 2 or gh < 2:
        return False
    j = min(y // step, gh - 2)
    ya, yb = min(j * step, height - 1), min((j + 1) * step, height - 1)
    i = min(x // step, gw - 2)
    xa, xb = min(i * step, width - 1), min((i + 1) * step, width - 1)
    a = j * gw + i
    if (x == xa or x == xb) and (y == ya or y == yb):  # a grid pixel
        g = (a + 1 if x == xb else a) if y != yb else (a + gw + 1 if x == xb else a + gw)
        img[pix, 0], img[pix, 1], img[pix, 2] = grid[g, 0], grid[g, 1], grid[g, 2]
        return True
    if not _smooth(grid, cls, a, gw, tol):
        return False
    one = np.float32(1.0)
    fx = np.float32(x - xa) / np.float32(xb - xa)
    fy = np.float32(y - ya) / np.float32(yb - ya)
    for ch in range(3):
        top = (one - fx) * np.float32(grid[a, ch]) + fx * np.float32(grid[a + 1, ch])
        bot = (one - fx) * np.float32(grid[a + gw, ch]) + fx * np.float32(grid[a + gw + 1, ch])
        img[pix, ch] = np.uint8((one - fy) * top + fy * bot + np.float32(0.5))
    return True


@serialised
@nb.njit(parallel=True, cache=True)
def _fill(grid, cls, width, height, step, tol, img, pending):
    """fill_pixel over the frame: pending marks the pixels left to trace. Returns the rough cells."""
    gw, gh = (width - 2 + step) // step + 1, (height - 2 + step) // step + 1
    rough = np.zeros(gh - 1, np.int64)
    for j in nb.prange(gh - 1):
        for i in range(gw - 1):
            rough[j] += not _smooth(grid, cls, j * gw + i, gw, tol)
    for y in nb.prange(height):
        for x in range(width):
            pix = y * width + x
            pending[pix] = not fill_pixel(grid, cls, x, y, width, height, step, gw, gh, tol, img, pix)
    return rough.sum()


@nb.njit(inline="always", cache=True)
def _smooth(grid, cls, a, gw, tol):
    """Cell a (corners a, a + 1, a + gw, a + gw + 1): one class, every channel within tol."""
    q0, q1, q2, q3 = a, a + 1, a + gw, a + gw + 1
    if not (cls[q1] == cls[q0] and cls[q2] == cls[q0] and cls[q3] == cls[q0]):
        return False
    for ch in range(3):
        lo = min(min(int(grid[q0, ch]), int(grid[q1, ch])), min(int(grid[q2, ch]), int(grid[q3, ch])))
        hi = max(max(int(grid[q0, ch]), int(grid[q1, ch])), max(int(grid[q2, ch]), int(grid[q3, ch])))
        if hi - lo > tol:
            return False
    return True


def host_refined(backend, prep, camera, width: int, height: int, step: int = 4, tol: int = TOL) -> dict:
    """Coarse to fine on any backend, through its trace and occluded: the coarse pass's rays
    traced and shaded (rtbench.core.shading), _fill, then the pending pixels' rays."""
    width, height = check_resolution(width, height)
    step = check_step(width, height, step)
    t0 = time.perf_counter()
    scene = prep.scene
    o, d = camera.rays(width, height)
    if step == 1:  # every pixel is a corner: the full frame, traced once
        rgb, _, n_shadow = _shade(backend, prep, scene, camera, o, d)
        return {"image": rgb.reshape(height, width, 3), "primary_rays": int(len(o)), "shadow_rays": int(n_shadow),
                "refined_cells": 0, "cells": 0, "traced": np.ones((height, width), bool),
                "wall_ms": (time.perf_counter() - t0) * 1e3}
    gx, gy = grid_axes(width, height, step)
    corner = (gy[:, None] * width + gx[None, :]).ravel()
    rgb_c, cls_c, n_shadow = _shade(backend, prep, scene, camera, o[corner], d[corner])
    img = np.empty((height * width, 3), np.uint8)
    pending = np.empty(height * width, np.bool_)
    n_rough = _fill(rgb_c, cls_c.astype(np.uint8), width, height, step, tol, img, pending)
    pix = np.flatnonzero(pending)
    traced = pending.copy()
    traced[corner] = True
    n_primary = len(corner) + len(pix)
    if len(pix):
        rgb_f, _, n_fine_shadow = _shade(backend, prep, scene, camera, o[pix], d[pix])
        img[pix] = rgb_f
        n_shadow += n_fine_shadow
    return {"image": img.reshape(height, width, 3), "primary_rays": int(n_primary), "shadow_rays": int(n_shadow),
            "refined_cells": int(n_rough), "cells": int((len(gx) - 1) * (len(gy) - 1)),
            "traced": traced.reshape(height, width), "wall_ms": (time.perf_counter() - t0) * 1e3}


def compare_refined(backend, prep, camera, width, height, steps=STEPS, repeats: int = 3, tol: int = TOL) -> list[dict]:
    """Per step: rays, time and PSNR of the coarse-to-fine frame against the backend's own full
    frame, medians of ``repeats``. A backend with native coarse to fine is compared with its own
    render() on its frame time (``timing`` gpu: CUDA events; cpu: the kernel's wall time); any
    other with the host pipeline at step 1 (every pixel through trace + occluded) on wall time."""
    native = backend.native_refine
    timing = ("gpu" if backend.kind == "gpu" else "cpu") if native else "wall"
    if native:
        full = [backend.render(prep, camera, width, height) for _ in range(repeats)]
        base_img, base_rays = full[-1].image, full[-1].rays
        full_ms = float(np.median([f.timings["frame_ms"] for f in full]))
    else:
        full = [render_refined(backend, prep, camera, width, height, 1, tol) for _ in range(repeats)]
        base_img, base_rays = full[-1]["image"], full[-1]["primary_rays"] + full[-1]["shadow_rays"]
        full_ms = float(np.median([f["wall_ms"] for f in full]))
    key = "frame_ms" if native else "wall_ms"
    # per-pixel traversal work (nodes + triangles) of the full frame, where the backend counts it
    heat = getattr(full[-1], "heat", None)
    rows = []
    for s in steps:
        runs = [render_refined(backend, prep, camera, width, height, s, tol) for _ in range(repeats)]
        r = runs[-1]
        ms = float(np.median([x[key] for x in runs]))
        work = chains = None
        if heat is not None:  # which pixels were traced: the host pipeline's mask (same cells)
            mask = r["traced"] if "traced" in r else host_refined(backend, prep, camera, width, height, s, tol)["traced"]
            work = float(heat[mask].sum() / max(heat.sum(), 1))
            fine = mask.copy()  # the pixels the refinement pass traces, corners excluded
            gx, gy = grid_axes(width, height, s)
            fine[np.ix_(gy, gx)] = False
            full_c, fine_c = warp_chains(heat), warp_chains(np.where(fine, heat, 0))
            chains = (float(fine_c.sum() / max(full_c.sum(), 1)), float(fine_c.max() / max(full_c.max(), 1)),
                      float((fine_c > 0).mean()))
        rows.append({"step": s, "primary_rays": r["primary_rays"], "shadow_rays": r["shadow_rays"],
                     "ray_fraction": (r["primary_rays"] + r["shadow_rays"]) / base_rays,
                     # the traced pixels' share of the full frame's traversal work: 1 / it bounds
                     # the speed-up better than the ray fraction (edge pixels are the costly ones)
                     "work_fraction": work,
                     # the refinement pass alone, by warp tiles (SIMT: a warp lasts its longest pixel):
                     # its summed warp time and its longest warp against the full frame's, and the
                     # share of warps with a pixel to trace
                     **dict(zip(("fine_warp_time", "fine_longest_warp", "fine_busy_warps"), chains or (None,) * 3)),
                     "refined_cells": r.get("refined_cells"), "cells": r.get("cells"),
                     "ms": ms, "full_ms": full_ms, "timing": timing,
                     "compacted": r.get("compact"),  # native: refined pixels traced from a queue
                     "speedup": full_ms / ms if ms > 0 else None, "psnr_db": shading.psnr(base_img, r["image"]),
                     "pixels_off": int((np.abs(base_img.astype(int) - r["image"]).max(axis=2) > 8).sum())})
    return rows
