"""BVHs shared by every backend that does not build its own: build, flatten, describe."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import RtbenchError
from .flatten import flatten, leaf_triangles, node_views
from .layout import BVH_NODE
from .stats import bvh_stats
from .tree import BuildTree

BUILDERS = ("binned", "thesis")


@dataclass
class BVH:
    nodes: np.ndarray  # BVH_NODE records, root at 0
    tri_order: np.ndarray  # leaf slot -> original triangle id
    tris: np.ndarray  # TRI_MT records in leaf order
    builder: str
    build_s: float
    tree: BuildTree = field(repr=False, default=None)
    _stats: dict | None = field(default=None, repr=False)

    @property
    def stats(self) -> dict:
        if self._stats is None:
            self._stats = bvh_stats(self.nodes)
        return self._stats

    def views(self):
        return node_views(self.nodes)

    def tri_array(self) -> np.ndarray:
        """(F, 12) float32 view of the leaf-ordered triangles."""
        return self.tris.view(np.float32).reshape(-1, 12)


def build(scene, builder: str = "binned") -> BVH:
    from .binned import build_binned
    from .thesis import build_thesis

    from ..memory import BVH_BYTES_PER_TRIANGLE, check_host

    if builder not in BUILDERS:
        raise RtbenchError(f"unknown BVH builder '{builder}'; valid: {', '.join(BUILDERS)}")
    n = scene.n_triangles
    need = BVH_BYTES_PER_TRIANGLE * n + (0 if scene._tri is not None else 36 * n)  # + the triangles, once
    check_host(f"{scene.name}: a BVH of {n} triangles", need,
               f" ({builder} builder, about {BVH_BYTES_PER_TRIANGLE} bytes a triangle)")
    tris = scene.triangles
    if builder == "binned":
        tree = build_binned(tris)
    elif builder == "thesis":
        tree = build_thesis(tris)
    else:
        raise RtbenchError(f"unknown BVH builder '{builder}'; valid: {', '.join(BUILDERS)}")
    nodes = flatten(tree)
    return BVH(nodes, tree.tri_order, leaf_triangles(tris, tree.tri_order), tree.builder, tree.build_s, tree)


__all__ = ["BVH", "BVH_NODE", "BUILDERS", "build", "bvh_stats"]
