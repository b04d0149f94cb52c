"""LBVH, built on the GPU (lbvh.cu), and its numpy mirror.

``build_device`` runs the whole build on device arrays and returns BVH_NODE records (children
adjacent, parents before children, level order) and the leaf order, ready for any traversal.
``build_lbvh`` wraps it as a :class:`rtbench.core.bvh.BVH` on the host. ``reference`` is the same
algorithm in numpy, step for step in the same float32 arithmetic, so tests can check the GPU's
tree node for node and the Morton code / Karras split logic is testable without a GPU.
"""

from __future__ import annotations

import time

import numpy as np

from rtbench.core.bvh import BVH
from rtbench.core.bvh.flatten import leaf_triangles
from rtbench.core.bvh.layout import BVH_NODE, MAX_DEPTH
from rtbench.core.errors import RtbenchError

F32 = np.float32
MAX_LEAF = 4  # as the binned builder
# The treelet rounds of builder "lbvh-treelet": round r restructures the treelets whose root holds
# >= TREELET_GAMMAS[r] triangles. Karras & Aila 2013 start at gamma = the treelet size (7) and
# double it each round, three rounds: most of the gain is in the first round, and a round costs
# about what it searches (the nodes over gamma: ~n/4 at 7, n/9 at 14, n/18 at 28). SAH / binned
# (CPU emulation of lbvh.cu) and treelets searched, against two full rounds (7, 7), the old pass:
#   rounds       cow      grid 4x4 (1.1M)  searched
#   7            1.072    1.077            0.52
#   7,7          1.035    1.054            1
#   7,14         1.042    1.058            0.75
#   7,14,28      1.033    1.053            0.86
#   7,7,7        1.024    1.046            1.48
# (7, 14, 28): the quality of (7, 7) for 0.86 of its searches; with the warp's cheaper search 241 ms
# of GPU at 71M triangles on an H100 against the old pass's 457 (results/gpu-prepare/p71, whose
# rounds step times the other schedules: benchmarks/gpu_prepare.py --steps rounds).
TREELET_GAMMAS = (7, 14, 28)
# the build's steps, each timed by CUDA events (build_device's phase_ms; all 0 for one triangle)
PHASES = ("morton", "sort", "radix_tree", "bottom_up", "treelet", "emit")
BLOCK = 256  # lbvh.cu's TREELET_BLOCK: treelet_pass's shared scratch is sized for it


def _depth_error(depth):
    return RtbenchError(f"LBVH is {depth} levels deep, more than the traversal stack allows ({MAX_DEPTH}); "
                        "use the binned builder for this scene")


# ---------------------------------------------------------------- GPU

# builds of this process that have run once (treelet or not): the first paid 98 ms against 12 ms
# at 69k triangles in gpu-big-scenes, as rtbench.core.bvh.binned warms its numba build
_WARM: set = set()


def build_device(tri3, max_leaf: int = MAX_LEAF, treelet: bool = False, gammas=None) -> dict:
    """tri3: cupy (F, 3, 3) float32 on the device. Returns nodes (cupy (M, 8) float32, the
    BVH_NODE bytes), tri_order (cupy int32), depth, level_sizes, build_ms (wall, synchronised)
    and phase_ms. ``treelet``: the TREELET_GAMMAS rounds of treelet restructuring before the
    emission (the quality pass; treelet_rounds_ms: each round's GPU time; ``gammas``: other rounds,
    for measuring them). Running out of GPU memory anywhere in it is one RtbenchError."""
    import cupy as cp

    try:
        if treelet not in _WARM:  # NVRTC's compile and cupy's first kernels outside the timed build
            from rtbench.core.scenes import plane

            _build_device(cp.asarray(plane(8).triangles), max_leaf, treelet, gammas)
            _WARM.add(treelet)
        return _build_device(tri3, max_leaf, treelet, gammas)
    except cp.cuda.memory.OutOfMemoryError:
        free, total = cp.cuda.runtime.memGetInfo()
        raise RtbenchError(f"GPU out of memory building the LBVH of {int(tri3.shape[0])} triangles: "
                           f"{free / 2**20:.1f} MiB free of {total / 2**20:.1f} MiB") from None


def _build_device(tri3, max_leaf, treelet, gammas=None):
    import cupy as cp

    from . import alloc, load_module

    mod = load_module("lbvh.cu")
    if gammas is not None and not all(isinstance(g, (int, np.integer)) and g > 0 for g in gammas):
        raise RtbenchError(f"treelet gammas must be positive whole numbers, got {gammas!r}")
    n = int(tri3.shape[0])
    i32 = np.int32
    grid = lambda m: ((m + BLOCK - 1) // BLOCK,)  # noqa: E731
    cp.cuda.Device().synchronize()
    ev = [cp.cuda.Event() for _ in range(len(PHASES) + 1)]
    t0 = time.perf_counter()
    ev[0].record()
    if n == 1:
        t = tri3.reshape(3, 3)
        nodes = cp.zeros((1, 8), cp.float32)
        nodes[0, 0:3] = t.min(axis=0)
        nodes[0, 4:7] = t.max(axis=0)
        nodes.view(cp.int32)[0, 3] = 0
        nodes.view(cp.int32)[0, 7] = 1
        order = cp.zeros(1, cp.int32)
        cp.cuda.Device().synchronize()
        ms = (time.perf_counter() - t0) * 1e3
        return {"nodes": nodes, "tri_order": order, "depth": 0, "level_sizes": [1], "build_ms": ms,
                "phase_ms": dict.fromkeys(PHASES, 0.0), "treelet_rounds_ms": []}
    cent = alloc((3, n), np.float32, "LBVH centroids")
    mod.get_function("centroids")(grid(n), (BLOCK,), (tri3, i32(n), cent))
    bounds = cp.concatenate([cent.min(axis=1), cent.max(axis=1)])
    keys = alloc(n, np.uint64, "LBVH Morton keys")
    mod.get_function("morton_keys")(grid(n), (BLOCK,), (cent, i32(n), bounds, keys))
    del cent
    ev[1].record()
    # stable, as the mirror's: equal codes keep the triangles' order
    ids = cp.argsort(keys).astype(cp.int32)
    keys = keys[ids]
    ev[2].record()
    total = 2 * n - 1
    child = alloc(2 * (n - 1), np.int32, "LBVH children")
    parent = alloc(total, np.int32, "LBVH parents")
    rng = alloc(2 * (n - 1), np.int32, "LBVH ranges")
    mod.get_function("radix_tree")(grid(n - 1), (BLOCK,), (keys, i32(n), child, parent, rng))
    ev[3].record()
    box = alloc(total * 6, np.float32, "LBVH boxes")
    cnt = alloc(total, np.int32, "LBVH counts")
    cost = alloc(total, np.float32, "LBVH costs")
    collapse = alloc(total, np.int32, "LBVH collapse flags")
    flags = cp.zeros(n - 1, cp.int32)
    del keys  # the tree has what it needed of them
    mod.get_function("bottom_up")(grid(n), (BLOCK,), (tri3, ids, i32(n), child, parent, i32(max_leaf), box, cnt, cost,
                                                       collapse, flags))
    ev[4].record()
    rounds = []  # an event after each round: the GPU time of each, with no host sync between them
    for gamma in ((TREELET_GAMMAS if gammas is None else gammas) if treelet else ()):
        flags.fill(0)
        mod.get_function("treelet_pass")(grid(n), (BLOCK,), (i32(n), i32(gamma), child, parent, i32(max_leaf), box,
                                                              cnt, cost, collapse, flags))
        rounds.append(cp.cuda.Event())
        rounds[-1].record()
    ev[5].record()
    nodes = alloc((total, 8), np.float32, "LBVH nodes")
    front = cp.zeros(1, cp.int32)
    slot = cp.zeros(1, cp.int32)
    m, base, levels = 1, 1, 0
    sizes = []
    f_flags, f_emit = mod.get_function("level_flags"), mod.get_function("level_emit")
    f_flags2, f_emit2 = mod.get_function("level_flags2"), mod.get_function("level_emit2")
    order = alloc(n, np.int32, "LBVH leaf order") if treelet else None
    tri_base = 0
    while m > 0:
        inner = alloc(m, np.int32, "LBVH level")
        nf = ns = None
        if not treelet:  # leaves are key ranges: first = range start
            f_flags(grid(m), (BLOCK,), (front, i32(m), i32(n), collapse, inner))
            incl = cp.cumsum(inner, dtype=cp.int32)
            k = int(incl[-1])  # the one host sync per level
            excl = incl - inner
            nf = alloc(max(2 * k, 1), np.int32, "LBVH level")
            ns = alloc(max(2 * k, 1), np.int32, "LBVH level")
            f_emit(grid(m), (BLOCK,), (front, slot, i32(m), i32(n), inner, excl, i32(base), child, rng, box, nodes,
                                       nf, ns))
        else:  # restructured: each leaf gathers its subtree's triangles at the next free place
            leafcnt = alloc(m, np.int32, "LBVH level")
            f_flags2(grid(m), (BLOCK,), (front, i32(m), i32(n), collapse, cnt, inner, leafcnt))
            incl = cp.cumsum(inner, dtype=cp.int32)
            lincl = cp.cumsum(leafcnt, dtype=cp.int32)
            k, tris_here = (int(v) for v in cp.stack([incl[-1], lincl[-1]]).get())
            nf = alloc(max(2 * k, 1), np.int32, "LBVH level")
            ns = alloc(max(2 * k, 1), np.int32, "LBVH level")
            f_emit2(grid(m), (BLOCK,), (front, slot, i32(m), i32(n), inner, incl - inner, i32(base), lincl - leafcnt,
                                        i32(tri_base), child, cnt, box, ids, nodes, nf, ns, order))
            tri_base += tris_here
        sizes.append(m)
        base += 2 * k
        front, slot, m = nf, ns, 2 * k
        levels += 1
    ev[6].record()
    if not treelet:
        order = ids
    cp.cuda.Device().synchronize()
    ms = (time.perf_counter() - t0) * 1e3
    depth = levels - 1
    if depth > MAX_DEPTH:
        raise _depth_error(depth)
    phase = {nm: cp.cuda.get_elapsed_time(ev[i], ev[i + 1]) for i, nm in enumerate(PHASES)}
    marks = [ev[4], *rounds]
    rounds_ms = [cp.cuda.get_elapsed_time(a, b) for a, b in zip(marks, marks[1:])]
    return {"nodes": nodes[:base], "tri_order": order, "depth": depth, "level_sizes": sizes, "build_ms": ms,
            "phase_ms": phase, "treelet_rounds_ms": rounds_ms}


_SAH_TERM = None


def stats(out: dict) -> dict:
    """rtbench.core.bvh.stats.bvh_stats of a build_device result, on the device (the tree is not
    downloaded): the level order gives every node's depth; the SAH cost is sah_cost's sum (float64
    areas, c_trav = c_tri = 1) in another order, equal to a few ulps."""
    import cupy as cp

    global _SAH_TERM
    if _SAH_TERM is None:
        _SAH_TERM = cp.ReductionKernel(
            "float32 x0, float32 y0, float32 z0, float32 x1, float32 y1, float32 z1, int32 c", "float64 s",
            "_rt_area(x0, y0, z0, x1, y1, z1) * (c > 0 ? (double)c : 1.0)", "a + b", "s = a", "0", "rtbench_sah",
            preamble="""__device__ double _rt_area(float x0, float y0, float z0, float x1, float y1, float z1) {
                double dx = fmax((double)x1 - x0, 0.0), dy = fmax((double)y1 - y0, 0.0), dz = fmax((double)z1 - z0, 0.0);
                return dx * dy + dy * dz + dz * dx; }""")
    nodes = out["nodes"]
    f, c = nodes, nodes.view(cp.int32)[:, 7]
    sizes = np.asarray(out["level_sizes"], np.int64)
    ends = np.cumsum(sizes)
    leaf = c > 0
    leaves_upto = cp.cumsum(leaf, dtype=cp.int64)[cp.asarray(ends - 1)]  # leaves in levels 0..L
    big = np.iinfo(np.int32).max
    total = _SAH_TERM(f[:, 0], f[:, 1], f[:, 2], f[:, 4], f[:, 5], f[:, 6], c)
    root = _SAH_TERM(f[:1, 0], f[:1, 1], f[:1, 2], f[:1, 4], f[:1, 5], f[:1, 6], cp.zeros(1, cp.int32))
    vals = cp.stack([leaves_upto.astype(cp.float64)[-1], cp.where(leaf, c, big).min().astype(cp.float64),
                     c.max().astype(cp.float64), c.sum(dtype=cp.int64).astype(cp.float64), total, root]).get()
    per_level = np.diff(np.concatenate([[0], leaves_upto.get()]))
    n_leaves, lmin, lmax, n_tris, tot, root_a = vals
    depth_max = len(sizes) - 1
    return {
        "nodes": int(nodes.shape[0]),
        "leaves": int(n_leaves),
        "depth_max": int(depth_max),
        "depth_mean_leaf": float((per_level * np.arange(len(sizes))).sum() / n_leaves),
        "leaf_size_min": int(lmin),
        "leaf_size_mean": float(n_tris / n_leaves),
        "leaf_size_max": int(lmax),
        "sah_cost": float(tot / (root_a if root_a > 0 else 1.0)),
        "bytes": int(nodes.nbytes),
    }


def to_host_nodes(nodes_dev) -> np.ndarray:
    return np.ascontiguousarray(nodes_dev.get()).view(BVH_NODE).reshape(-1)


def build_lbvh(scene, max_leaf: int = MAX_LEAF, treelet: bool = False) -> BVH:
    """The GPU LBVH of a scene as a host BVH (build_s: the GPU build, upload excluded)."""
    from . import to_device

    tris = scene.triangles
    out = build_device(to_device(tris, "triangles"), max_leaf, treelet)
    nodes = to_host_nodes(out["nodes"])
    order = out["tri_order"].get()
    name = "lbvh-treelet" if treelet else "lbvh"
    return BVH(nodes, order, leaf_triangles(tris, order), name, out["build_ms"] / 1e3)


# ---------------------------------------------------------------- numpy mirror

CODE_BITS = 21  # Morton code bits an axis: the 63-bit key


def expand21(v: np.ndarray) -> np.ndarray:
    """Spread the low 21 bits of v so that bit k lands on bit 3k."""
    v = v.astype(np.uint64) & np.uint64(0x1FFFFF)
    for shift, mask in ((32, 0x1F00000000FFFF), (16, 0x1F0000FF0000FF), (8, 0x100F00F00F00F00F),
                        (4, 0x10C30C30C30C30C3), (2, 0x1249249249249249)):
        v = (v | (v << np.uint64(shift))) & np.uint64(mask)
    return v


def centroids(tris: np.ndarray) -> np.ndarray:
    t = np.asarray(tris, F32)
    return (t.min(axis=1) + t.max(axis=1)) * F32(0.5)


def morton_keys(cent: np.ndarray) -> np.ndarray:
    """The 63-bit Morton codes of lbvh.cu's morton_keys (CODE_BITS an axis, cubic cells)."""
    cb = CODE_BITS
    lo, hi = cent.min(axis=0), cent.max(axis=0)
    ext = (hi - lo).max()
    scale = F32(F32(1 << cb) / ext) if ext > 0 else F32(0)
    q = np.clip(((cent - lo) * scale).astype(np.int64), 0, (1 << cb) - 1)
    code = (expand21(q[:, 0]) << np.uint64(2)) | (expand21(q[:, 1]) << np.uint64(1)) | expand21(q[:, 2])
    return code


def _bitlen(v: np.ndarray) -> np.ndarray:
    """Bit length of uint64 values below 2**32 (frexp's exponent is exact there)."""
    return np.where(v > 0, np.frexp(v.astype(np.float64))[1], 0)


def clz64(x: np.ndarray) -> np.ndarray:
    x = x.astype(np.uint64)
    hi, lo = x >> np.uint64(32), x & np.uint64(0xFFFFFFFF)
    return 64 - np.where(hi > 0, 32 + _bitlen(hi), _bitlen(lo))


def _delta(keys, i, j):
    """lbvh.cu's delta: equal keys count as (key, position)."""
    n = len(keys)
    ok = (j >= 0) & (j < n)
    jj = np.clip(j, 0, n - 1)
    x = keys[i] ^ keys[jj]
    tie = 32 + clz64((np.asarray(i) ^ jj).astype(np.uint64))  # 64 + the 32-bit positions' common prefix
    return np.where(ok, np.where(x == 0, tie, clz64(x)), -1)


def radix_tree(keys: np.ndarray):
    """Karras's construction, vectorised over the internal nodes: (child (n-1, 2), range (n-1, 2))."""
    n = len(keys)
    i = np.arange(n - 1, dtype=np.int64)
    d = np.where(_delta(keys, i, i + 1) - _delta(keys, i, i - 1) > 0, 1, -1)
    dmin = _delta(keys, i, i - d)
    lmax = np.full(n - 1, 2, np.int64)
    grow = _delta(keys, i, i + lmax * d) > dmin
    while grow.any():
        lmax[grow] *= 2
        grow = grow & (_delta(keys, i, i + lmax * d) > dmin)
    l = np.zeros(n - 1, np.int64)
    t = lmax // 2
    while (t >= 1).any():
        act = t >= 1
        step = act & (_delta(keys, i, i + (l + t) * d) > dmin)
        l[step] += t[step]
        t = t // 2
    j = i + l * d
    dnode = _delta(keys, i, j)
    s = np.zeros(n - 1, np.int64)
    t = (l + 1) // 2
    done = np.zeros(n - 1, bool)
    while not done.all():
        step = ~done & (_delta(keys, i, i + (s + t) * d) > dnode)
        s[step] += t[step]
        done |= t == 1
        t = (t + 1) // 2
    g = i + s * d + np.minimum(d, 0)
    lo, hi = np.minimum(i, j), np.maximum(i, j)
    left = np.where(lo == g, (n - 1) + g, g)
    right = np.where(hi == g + 1, (n - 1) + g + 1, g + 1)
    return np.stack([left, right], 1), np.stack([lo, hi], 1)


def _half_area(b):
    dx, dy, dz = b[:, 3] - b[:, 0], b[:, 4] - b[:, 1], b[:, 5] - b[:, 2]
    return (dx * dy + dy * dz) + dz * dx


def reference(tris: np.ndarray, max_leaf: int = MAX_LEAF):
    """The GPU build in numpy: (BVH_NODE array, tri_order, depth), equal to build_device's."""
    tris = np.asarray(tris, F32)
    n = len(tris)
    if n == 1:
        nodes = np.zeros(1, BVH_NODE)
        nodes["bmin"][0], nodes["bmax"][0] = tris[0].min(axis=0), tris[0].max(axis=0)
        nodes["count"][0] = 1
        return nodes, np.zeros(1, np.int32), 0
    codes = morton_keys(centroids(tris))
    order = np.argsort(codes, kind="stable")
    keys = codes[order]
    child, rng = radix_tree(keys)
    total = 2 * n - 1
    box = np.zeros((total, 6), F32)
    t = tris[order]
    box[n - 1:, :3], box[n - 1:, 3:] = t.min(axis=1), t.max(axis=1)
    cnt = np.zeros(total, np.int64)
    cnt[n - 1:] = 1
    cost = np.zeros(total, F32)
    cost[n - 1:] = _half_area(box[n - 1:])
    collapse = np.zeros(total, bool)
    ready = np.zeros(total, bool)
    ready[n - 1:] = True
    todo = np.arange(n - 1)
    while len(todo):
        l, r = child[todo, 0], child[todo, 1]
        now = ready[l] & ready[r]
        p, l, r = todo[now], l[now], r[now]
        box[p, :3] = np.minimum(box[l, :3], box[r, :3])
        box[p, 3:] = np.maximum(box[l, 3:], box[r, 3:])
        cnt[p] = cnt[l] + cnt[r]
        a = _half_area(box[p])
        inner = (a + cost[l]) + cost[r]
        leaf = a * cnt[p].astype(F32)
        col = (cnt[p] <= max_leaf) & (leaf <= inner)
        collapse[p] = col
        cost[p] = np.where(col, leaf, inner)
        ready[p] = True
        todo = todo[~now]
    nodes = np.zeros(total, BVH_NODE)
    front, slot = np.zeros(1, np.int64), np.zeros(1, np.int64)
    base, levels = 1, 0
    while len(front):
        x = front
        inner = (x < n - 1) & ~collapse[x]
        excl = np.cumsum(inner) - inner
        nodes["bmin"][slot], nodes["bmax"][slot] = box[x, :3], box[x, 3:]
        leaf_tri = x >= n - 1
        lf = np.where(inner, base + 2 * excl, np.where(leaf_tri, x - (n - 1), rng[np.minimum(x, n - 2), 0]))
        ct = np.where(inner, 0, np.where(leaf_tri, 1, rng[np.minimum(x, n - 2), 1] - rng[np.minimum(x, n - 2), 0] + 1))
        nodes["left_first"][slot], nodes["count"][slot] = lf, ct
        xi = x[inner]
        k = len(xi)
        nf = np.empty(2 * k, np.int64)
        nf[0::2], nf[1::2] = child[xi, 0], child[xi, 1]
        ns = np.empty(2 * k, np.int64)
        ns[0::2] = base + 2 * np.arange(k)
        ns[1::2] = ns[0::2] + 1
        base += 2 * k
        front, slot = nf, ns
        levels += 1
    return nodes[:base], order.astype(np.int32), levels - 1
