"""The build tree every builder returns, apart from the flattened traversal array."""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np


@dataclass
class BuildTree:
    """Nodes in creation order. ``left``/``right`` are -1 for leaves; a leaf holds
    ``tri_order[first:first + count]`` (original triangle ids)."""

    bmin: np.ndarray  # (n, 3) float32
    bmax: np.ndarray  # (n, 3) float32
    left: np.ndarray  # (n,) int32
    right: np.ndarray  # (n,) int32
    first: np.ndarray  # (n,) int32
    count: np.ndarray  # (n,) int32
    tri_order: np.ndarray  # (F,) int32
    builder: str = ""
    build_s: float = 0.0

    @property
    def n_nodes(self) -> int:
        return int(self.left.shape[0])


def triangle_boxes(tris: np.ndarray):
    """Per-triangle AABBs and centroids (the thesis's BoundingBoxList)."""
    tmin = tris.min(axis=1).astype(np.float32)
    tmax = tris.max(axis=1).astype(np.float32)
    cent = (0.5 * (tmin.astype(np.float64) + tmax)).astype(np.float32)
    return np.ascontiguousarray(tmin), np.ascontiguousarray(tmax), np.ascontiguousarray(cent)


@nb.njit(cache=True, inline="always")
def half_area(x0, y0, z0, x1, y1, z1):
    """Half the surface area of a box: the thesis's SAH(AABB) without the count (formula 4.1)."""
    dx, dy, dz = x1 - x0, y1 - y0, z1 - z0
    return dx * dy + dy * dz + dz * dx
