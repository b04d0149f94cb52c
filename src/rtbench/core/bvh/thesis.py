"""The thesis's builder (Listings 4.3 and 4.4, formula 4.1), compiled with numba.

Top-down and recursive (here with an explicit stack): a node becomes a leaf below 4 triangles,
or when no left/right split lowers formula 4.1, SAH(AABB) = (x*y + y*z + z*x) * t, the parent's
cost being the bar to beat. Listing 4.4 moves a split "distance" along each axis; we try every
distinct position, i.e. a full sweep over the centroids sorted along each axis. That is what the
listing converges to, and it runs in O(n log^2 n): the bunny builds in well under a second where
the thesis's took minutes for 100k triangles.
"""

from __future__ import annotations

import time

import numba as nb
import numpy as np

from .layout import MAX_DEPTH
from .tree import BuildTree, half_area as _half_area, triangle_boxes


@nb.njit(cache=True)
def _build(tmin, tmax, cent, leaf_below):
    n = cent.shape[0]
    cap = 2 * n + 1
    bmin = np.empty((cap, 3), np.float32)
    bmax = np.empty((cap, 3), np.float32)
    left = np.full(cap, -1, np.int32)
    right = np.full(cap, -1, np.int32)
    first = np.zeros(cap, np.int32)
    count = np.zeros(cap, np.int32)
    idx = np.arange(n).astype(np.int32)
    la = np.empty(n, np.float64)
    stack = np.empty((MAX_DEPTH + 2, 4), np.int64)
    sp = 0
    stack[0, 0], stack[0, 1], stack[0, 2], stack[0, 3] = 0, 0, n, 0
    sp = 1
    n_nodes = 1
    while sp > 0:
        sp -= 1
        node, s, e, depth = stack[sp, 0], stack[sp, 1], stack[sp, 2], stack[sp, 3]
        lo0 = lo1 = lo2 = np.inf
        hi0 = hi1 = hi2 = -np.inf
        for k in range(s, e):
            t = idx[k]
            lo0 = min(lo0, tmin[t, 0]); lo1 = min(lo1, tmin[t, 1]); lo2 = min(lo2, tmin[t, 2])
            hi0 = max(hi0, tmax[t, 0]); hi1 = max(hi1, tmax[t, 1]); hi2 = max(hi2, tmax[t, 2])
        bmin[node, 0], bmin[node, 1], bmin[node, 2] = lo0, lo1, lo2
        bmax[node, 0], bmax[node, 1], bmax[node, 2] = hi0, hi1, hi2
        cnt = e - s
        first[node], count[node] = s, cnt
        if cnt < leaf_below or depth >= MAX_DEPTH:
            continue
        best = _half_area(lo0, lo1, lo2, hi0, hi1, hi2) * cnt  # the parent's SAH: the bar
        best_axis, best_i = -1, -1
        for axis in range(3):
            seg = idx[s:e]
            order = np.argsort(cent[seg, axis], kind="mergesort")
            srt = seg[order]
            a0 = a1 = a2 = np.inf
            b0 = b1 = b2 = -np.inf
            for i in range(cnt):
                t = srt[i]
                a0 = min(a0, tmin[t, 0]); a1 = min(a1, tmin[t, 1]); a2 = min(a2, tmin[t, 2])
                b0 = max(b0, tmax[t, 0]); b1 = max(b1, tmax[t, 1]); b2 = max(b2, tmax[t, 2])
                la[i] = _half_area(a0, a1, a2, b0, b1, b2) * (i + 1)
            a0 = a1 = a2 = np.inf
            b0 = b1 = b2 = -np.inf
            for i in range(cnt - 1, 0, -1):
                t = srt[i]
                a0 = min(a0, tmin[t, 0]); a1 = min(a1, tmin[t, 1]); a2 = min(a2, tmin[t, 2])
                b0 = max(b0, tmax[t, 0]); b1 = max(b1, tmax[t, 1]); b2 = max(b2, tmax[t, 2])
                c = la[i - 1] + _half_area(a0, a1, a2, b0, b1, b2) * (cnt - i)
                if c < best:
                    best, best_axis, best_i = c, axis, i
        if best_axis < 0:
            continue  # no better split found: leaf
        seg = idx[s:e].copy()
        order = np.argsort(cent[seg, best_axis], kind="mergesort")
        for i in range(cnt):
            idx[s + i] = seg[order[i]]
        l, r = n_nodes, n_nodes + 1
        n_nodes += 2
        left[node], right[node], count[node] = l, r, 0
        stack[sp, 0], stack[sp, 1], stack[sp, 2], stack[sp, 3] = r, s + best_i, e, depth + 1
        stack[sp + 1, 0], stack[sp + 1, 1], stack[sp + 1, 2], stack[sp + 1, 3] = l, s, s + best_i, depth + 1
        sp += 2
    return bmin[:n_nodes], bmax[:n_nodes], left[:n_nodes], right[:n_nodes], first[:n_nodes], count[:n_nodes], idx


_WARM = []


def build_thesis(tris: np.ndarray, leaf_below: int = 4) -> BuildTree:
    if not _WARM:  # compile (or load from numba's cache) outside the timed build: once per process
        _WARM.append(_build(*triangle_boxes(np.zeros((2, 3, 3), np.float32) + np.arange(2, dtype=np.float32)[:, None, None]),
                            leaf_below))
    t0 = time.perf_counter()
    tmin, tmax, cent = triangle_boxes(tris)
    out = _build(tmin, tmax, cent, leaf_below)
    return BuildTree(*out, builder="thesis", build_s=time.perf_counter() - t0)
