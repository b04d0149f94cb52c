"""Statistics of a flattened BVH: the figures a results row carries."""

from __future__ import annotations

import numba as nb
import numpy as np


def _half_area(lo, hi):
    d = np.maximum(hi.astype(np.float64) - lo, 0.0)
    return d[..., 0] * d[..., 1] + d[..., 1] * d[..., 2] + d[..., 2] * d[..., 0]


@nb.njit(cache=True)
def _depths(left_first, count, depth):
    for i in range(left_first.shape[0]):  # children always come after their parent
        if count[i] == 0:
            c = left_first[i]
            depth[c] = depth[c + 1] = depth[i] + 1


def depths(nodes: np.ndarray) -> np.ndarray:
    depth = np.zeros(len(nodes), np.int64)
    _depths(np.ascontiguousarray(nodes["left_first"]), np.ascontiguousarray(nodes["count"]), depth)
    return depth


def sah_cost(nodes: np.ndarray, c_trav: float = 1.0, c_tri: float = 1.0) -> float:
    """Expected cost of a random ray (surface-area metric), relative to the root's area."""
    area = _half_area(nodes["bmin"], nodes["bmax"])
    root = area[0] if area[0] > 0 else 1.0
    leaf = nodes["count"] > 0
    return float((c_trav * area[~leaf].sum() + c_tri * (area[leaf] * nodes["count"][leaf]).sum()) / root)


def bvh_stats(nodes: np.ndarray) -> dict:
    leaf = nodes["count"] > 0
    sizes = nodes["count"][leaf]
    d = depths(nodes)
    return {
        "nodes": int(len(nodes)),
        "leaves": int(leaf.sum()),
        "depth_max": int(d.max()),
        "depth_mean_leaf": float(d[leaf].mean()),
        "leaf_size_min": int(sizes.min()),
        "leaf_size_mean": float(sizes.mean()),
        "leaf_size_max": int(sizes.max()),
        "sah_cost": sah_cost(nodes),
        "bytes": int(nodes.nbytes),
    }
