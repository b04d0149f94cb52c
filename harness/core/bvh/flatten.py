"""BuildTree -> traversal arrays. Children are made adjacent (right = left + 1) in depth-first
order, so one int names both; leaf triangles are re-laid in leaf order for the triangle test."""

from __future__ import annotations

import numba as nb
import numpy as np

from .layout import BVH_NODE, NODE64, THESIS_BOUNDS, THESIS_INFO, TRI_MT
from .tree import BuildTree


@nb.njit(cache=True)
def _flatten(left, right, first, count, bmin, bmax, out_f, out_i):
    n = left.shape[0]
    order = np.empty(n, np.int64)  # new slot -> old node
    order[0] = 0
    nxt = 1
    stack = np.empty(n + 1, np.int64)
    stack[0] = 0
    sp = 1
    while sp > 0:
        sp -= 1
        slot = stack[sp]
        old = order[slot]
        out_f[slot, 0:3] = bmin[old]
        out_f[slot, 4:7] = bmax[old]
        if left[old] < 0:
            out_i[slot, 3] = first[old]
            out_i[slot, 7] = count[old]
        else:
            order[nxt] = left[old]
            order[nxt + 1] = right[old]
            out_i[slot, 3] = nxt
            out_i[slot, 7] = 0
            stack[sp] = nxt + 1
            stack[sp + 1] = nxt
            sp += 2
            nxt += 2
    return nxt


def flatten(tree: BuildTree) -> np.ndarray:
    nodes = np.zeros(tree.n_nodes, BVH_NODE)
    f = nodes.view(np.float32).reshape(-1, 8)
    i = nodes.view(np.int32).reshape(-1, 8)
    used = _flatten(tree.left, tree.right, tree.first, tree.count, tree.bmin, tree.bmax, f, i)
    assert used == tree.n_nodes
    return nodes


def node_views(nodes: np.ndarray):
    """The same 32-byte records as float32 and int32 (N, 8) arrays: what numba kernels read."""
    return nodes.view(np.float32).reshape(-1, 8), nodes.view(np.int32).reshape(-1, 8)


def leaf_triangles(tris: np.ndarray, tri_order: np.ndarray) -> np.ndarray:
    """TRI_MT records in leaf order: v0 (w = original id), e1, e2."""
    t = tris[tri_order].astype(np.float32)
    out = np.zeros(len(tri_order), TRI_MT)
    out["v0"][:, :3] = t[:, 0]
    out["v0"][:, 3] = tri_order.astype(np.int32).view(np.float32)
    out["e1"][:, :3] = t[:, 1] - t[:, 0]
    out["e2"][:, :3] = t[:, 2] - t[:, 0]
    return out


def to_thesis(nodes: np.ndarray):
    """The thesis's three textures (Figure 4.3): bounds (min, max, centre as float4), info (int4)."""
    b = np.zeros(len(nodes), THESIS_BOUNDS)
    b["bmin"][:, :3] = nodes["bmin"]
    b["bmax"][:, :3] = nodes["bmax"]
    b["center"][:, :3] = 0.5 * (nodes["bmin"] + nodes["bmax"])
    info = np.zeros(len(nodes), THESIS_INFO)
    leaf = nodes["count"] > 0
    info["is_leaf"] = leaf
    info["a"] = nodes["left_first"]
    info["b"] = np.where(leaf, nodes["count"], nodes["left_first"] + 1)
    return b, info


def to_node64(nodes: np.ndarray) -> np.ndarray:
    """Aila-Laine 64-byte nodes: one per inner node, holding both children's boxes.
    A child reference >= 0 is an inner node's index in this array; a leaf child is ~first
    with its count in child[2 or 3]. A root that is itself a leaf becomes one node whose
    left child is that leaf and whose right child is empty (count 0, an inverted box)."""
    inner = np.flatnonzero(nodes["count"] == 0)
    if len(inner) == 0:
        out = np.zeros(1, NODE64)
        lo, hi = nodes["bmin"][0], nodes["bmax"][0]
        for k, ax in enumerate("xyz"):
            out[ax][0] = (lo[k], hi[k], np.inf, -np.inf)
        out["child"][0] = (~nodes["left_first"][0], -1, nodes["count"][0], 0)
        return out
    remap = np.full(len(nodes), -1, np.int64)
    remap[inner] = np.arange(len(inner))
    out = np.zeros(len(inner), NODE64)
    lc = nodes["left_first"][inner]
    rc = lc + 1
    for k, ax in enumerate("xyz"):
        out[ax][:, 0] = nodes["bmin"][lc, k]
        out[ax][:, 1] = nodes["bmax"][lc, k]
        out[ax][:, 2] = nodes["bmin"][rc, k]
        out[ax][:, 3] = nodes["bmax"][rc, k]
    for j, c in ((0, lc), (1, rc)):
        leaf = nodes["count"][c] > 0
        out["child"][:, j] = np.where(leaf, ~nodes["left_first"][c], remap[c])
        out["child"][:, 2 + j] = np.where(leaf, nodes["count"][c], 0)
    return out
