"""The build tree every builder returns, apart from the flattened traversal array."""

from __future__ import annotations

from dataclasses import dataclass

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
