"""Binned SAH builder (Wald 2007, "On fast construction of SAH-based BVHs"), compiled with numba.

Centroids are binned into ``nbins`` slots per axis; the split with the lowest SAH cost
C = 1 + (A_L N_L + A_R N_R) / A_P (traversal step and triangle test both cost 1) wins, and a node
stays a leaf when that is no cheaper than testing its triangles, up to ``max_leaf`` of them.
One pass per level, partitioned in place: millions of triangles in a few seconds on one core.
"""

from __future__ import annotations

import time

import numba as nb
import numpy as np

from .layout import MAX_DEPTH
from .tree import BuildTree, half_area as _half_area, triangle_boxes


@nb.njit(cache=True)
def _build(tmin, tmax, cent, nbins, max_leaf):
    n = cent.shape[0]
    cap = 2 * n + 1
    bmin = np.empty((cap, 3), np.float32)
    bmax = np.empty((cap, 3), np.float32)
    left = np.full(cap, -1, np.int32)
    right = np.full(cap, -1, np.int32)
    first = np.zeros(cap, np.int32)
    count = np.zeros(cap, np.int32)
    idx = np.arange(n).astype(np.int32)
    bin_n = np.zeros((3, nbins), np.int64)
    bin_lo = np.empty((3, nbins, 3), np.float32)
    bin_hi = np.empty((3, nbins, 3), np.float32)
    r_area = np.empty(nbins, np.float64)
    r_cnt = np.empty(nbins, np.int64)
    stack = np.empty((MAX_DEPTH + 2, 4), np.int64)
    stack[0, 0], stack[0, 1], stack[0, 2], stack[0, 3] = 0, 0, n, 0
    sp = 1
    n_nodes = 1
    while sp > 0:
        sp -= 1
        node, s, e, depth = stack[sp, 0], stack[sp, 1], stack[sp, 2], stack[sp, 3]
        lo = np.full(3, np.inf, np.float32)
        hi = np.full(3, -np.inf, np.float32)
        clo = np.full(3, np.inf, np.float32)
        chi = np.full(3, -np.inf, np.float32)
        for k in range(s, e):
            t = idx[k]
            for a in range(3):
                lo[a] = min(lo[a], tmin[t, a]); hi[a] = max(hi[a], tmax[t, a])
                clo[a] = min(clo[a], cent[t, a]); chi[a] = max(chi[a], cent[t, a])
        bmin[node] = lo
        bmax[node] = hi
        cnt = e - s
        first[node], count[node] = s, cnt
        if cnt <= 1 or depth >= MAX_DEPTH:
            continue
        parent_area = _half_area(lo[0], lo[1], lo[2], hi[0], hi[1], hi[2])
        bin_n[:] = 0
        bin_lo[:] = np.inf
        bin_hi[:] = -np.inf
        for k in range(s, e):
            t = idx[k]
            for a in range(3):
                ext = chi[a] - clo[a]
                if ext <= 0:
                    continue
                b = int((cent[t, a] - clo[a]) * (nbins / ext))
                b = min(max(b, 0), nbins - 1)
                bin_n[a, b] += 1
                for c in range(3):
                    bin_lo[a, b, c] = min(bin_lo[a, b, c], tmin[t, c])
                    bin_hi[a, b, c] = max(bin_hi[a, b, c], tmax[t, c])
        best, best_axis, best_b = np.inf, -1, -1
        for a in range(3):
            if chi[a] - clo[a] <= 0:
                continue
            x0 = y0 = z0 = np.inf
            x1 = y1 = z1 = -np.inf
            m = 0
            for b in range(nbins - 1, 0, -1):
                if bin_n[a, b] > 0:
                    x0 = min(x0, bin_lo[a, b, 0]); y0 = min(y0, bin_lo[a, b, 1]); z0 = min(z0, bin_lo[a, b, 2])
                    x1 = max(x1, bin_hi[a, b, 0]); y1 = max(y1, bin_hi[a, b, 1]); z1 = max(z1, bin_hi[a, b, 2])
                m += bin_n[a, b]
                r_cnt[b] = m
                r_area[b] = _half_area(x0, y0, z0, x1, y1, z1) if m > 0 else 0.0
            x0 = y0 = z0 = np.inf
            x1 = y1 = z1 = -np.inf
            m = 0
            for b in range(nbins - 1):
                if bin_n[a, b] > 0:
                    x0 = min(x0, bin_lo[a, b, 0]); y0 = min(y0, bin_lo[a, b, 1]); z0 = min(z0, bin_lo[a, b, 2])
                    x1 = max(x1, bin_hi[a, b, 0]); y1 = max(y1, bin_hi[a, b, 1]); z1 = max(z1, bin_hi[a, b, 2])
                m += bin_n[a, b]
                if m == 0 or r_cnt[b + 1] == 0:
                    continue
                c = _half_area(x0, y0, z0, x1, y1, z1) * m + r_area[b + 1] * r_cnt[b + 1]
                if c < best:
                    best, best_axis, best_b = c, a, b
        split_cost = 1.0 + best / parent_area if parent_area > 0 else np.inf
        if best_axis < 0:
            if cnt <= max_leaf:
                continue
            mid = s + cnt // 2  # all centroids coincide: halve in index order
        else:
            if split_cost >= cnt and cnt <= max_leaf:
                continue
            a = best_axis
            ext = chi[a] - clo[a]
            i, j = s, e - 1
            while i <= j:
                b = int((cent[idx[i], a] - clo[a]) * (nbins / ext))
                b = min(max(b, 0), nbins - 1)
                if b <= best_b:
                    i += 1
                else:
                    tmp = idx[i]; idx[i] = idx[j]; idx[j] = tmp
                    j -= 1
            mid = i
            if mid == s or mid == e:
                mid = s + cnt // 2
        l, r = n_nodes, n_nodes + 1
        n_nodes += 2
        left[node], right[node], count[node] = l, r, 0
        stack[sp, 0], stack[sp, 1], stack[sp, 2], stack[sp, 3] = r, mid, e, depth + 1
        stack[sp + 1, 0], stack[sp + 1, 1], stack[sp + 1, 2], stack[sp + 1, 3] = l, s, mid, depth + 1
        sp += 2
    return bmin[:n_nodes], bmax[:n_nodes], left[:n_nodes], right[:n_nodes], first[:n_nodes], count[:n_nodes], idx


_WARM = []


def build_binned(tris: np.ndarray, nbins: int = 32, max_leaf: int = 4) -> BuildTree:
    if not _WARM:  # compile (or load from numba's cache) outside the timed build: once per process
        _WARM.append(_build(*triangle_boxes(np.zeros((2, 3, 3), np.float32) + np.arange(2, dtype=np.float32)[:, None, None]),
                            nbins, max_leaf))
    t0 = time.perf_counter()
    tmin, tmax, cent = triangle_boxes(tris)
    out = _build(tmin, tmax, cent, nbins, max_leaf)
    return BuildTree(*out, builder="binned", build_s=time.perf_counter() - t0)
