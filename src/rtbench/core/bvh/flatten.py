"""BuildTree -> traversal arrays. Children are made adjacent (right = left + 1) in depth-first
order, so one int names both; leaf triangles are re-laid in leaf order for the triangle test."""

from __future__ import annotations

import numba as nb
import numpy as np

from .layout import BVH_NODE, NODE4, THESIS_BOUNDS, THESIS_INFO, TRI_MT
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


def to_node4(nodes: np.ndarray) -> np.ndarray:
    """BVH_NODE (binary, children adjacent) -> NODE4 (fast.cu's struct Node4): every inner node at
    an even depth becomes a 4-wide node whose children are its descendants two levels down (a leaf
    met earlier stays itself). An empty slot's box is lo = hi = +inf: every slab then misses it
    (an inverted box would not: the slab test orders each axis's two distances). Leaf references
    are ~first. A root that is itself a leaf becomes one node with that leaf in slot 0."""
    inner = nodes["count"] == 0
    lf = nodes["left_first"].astype(np.int64)
    n = len(nodes)
    depth = np.zeros(n, np.int64)
    front = np.array([0]) if inner[0] else np.zeros(0, np.int64)
    while len(front):  # parents come before children: level by level, vectorised
        c = lf[front]
        depth[c] = depth[c + 1] = depth[front] + 1
        kids = np.concatenate([c, c + 1])
        front = kids[inner[kids]]
    wide = np.flatnonzero(inner & (depth % 2 == 0)) if inner[0] else np.array([0])
    widx = np.full(n, -1, np.int64)
    widx[wide] = np.arange(len(wide))
    out = np.zeros(len(wide), NODE4)
    if not inner[0]:  # the root is a leaf
        slots = [np.array([0]), np.array([-1]), np.array([-1]), np.array([-1])]
    else:  # both children, each opened into its two children where it is an inner node
        slots = []
        for k in (lf[wide], lf[wide] + 1):
            open_ = inner[k]
            slots += [np.where(open_, lf[k], k), np.where(open_, lf[k] + 1, -1)]
    for j, k in enumerate(slots):
        ok = k >= 0
        kk = np.where(ok, k, 0)
        for a, ax in enumerate("xyz"):
            out["lo" + ax][:, j] = np.where(ok, nodes["bmin"][kk, a], np.inf)
            out["hi" + ax][:, j] = np.where(ok, nodes["bmax"][kk, a], np.inf)
        out["child"][:, j] = np.where(~ok, 0, np.where(inner[kk], widx[kk], ~lf[kk]))
    return out
