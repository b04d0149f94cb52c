"""The GPU LBVH builder: its numpy mirror checked on the CPU (Morton codes, Karras's splits, tree
invariants, a traversal that agrees with Embree), and the GPU build equal to the mirror node for
node where a GPU is available."""

from __future__ import annotations

import numpy as np
import pytest

import tracers
from harness.bvh import BVH
from harness.bvh.flatten import leaf_triangles
from harness.bvh.stats import bvh_stats
from harness.scenes import load_scene, plane, sphere
from tracers.cuda import lbvh

from conftest import need_model

WHY = tracers.availability("cuda")


def needs_gpu(f):
    """The gpu mark, and a skip that says why where the cuda backend can't run."""
    return pytest.mark.gpu(pytest.mark.skipif(WHY is not None, reason=f"cuda unavailable: {WHY}")(f))


def test_expand10_interleaves():
    v = np.arange(1024, dtype=np.uint64)
    e = lbvh.expand10(v)
    for bit in range(10):
        assert np.array_equal((e >> np.uint64(3 * bit)) & np.uint64(1), (v >> np.uint64(bit)) & np.uint64(1))
    assert int(e.max()) < 2**30


def test_clz64_matches_python():
    rng = np.random.default_rng(1)
    x = rng.integers(1, 2**63, 2000, dtype=np.uint64) >> rng.integers(0, 63, 2000).astype(np.uint64)
    x = np.maximum(x, 1)
    want = [64 - int(v).bit_length() for v in x]
    assert lbvh.clz64(x).tolist() == want


def test_morton_keys_unique_and_ordered():
    tris = sphere().triangles
    keys = lbvh.morton_keys(lbvh.centroids(tris))
    assert len(np.unique(keys)) == len(keys)
    assert np.array_equal(keys & np.uint64(0xFFFFFFFF), np.arange(len(keys), dtype=np.uint64))


def _brute_children(keys):
    """Karras's tree by definition: node covering [lo, hi] splits where the common prefix ends."""
    n = len(keys)
    out = {}

    def rec(lo, hi, node):
        if lo == hi:
            return
        common = 64 - int(keys[lo] ^ keys[hi]).bit_length()
        g = lo
        for k in range(lo, hi):
            if 64 - int(keys[lo] ^ keys[k + 1]).bit_length() > common:
                g = k + 1
        left = (n - 1) + g if lo == g else g
        right = (n - 1) + g + 1 if hi == g + 1 else g + 1
        out[node] = (left, right, lo, hi)
        rec(lo, g, left)
        rec(g + 1, hi, right)

    rec(0, n - 1, 0)
    return out


@pytest.mark.parametrize("n", [2, 3, 7, 64, 257])
def test_radix_tree_matches_definition(n):
    rng = np.random.default_rng(n)
    keys = np.sort(rng.choice(2**40, n, replace=False).astype(np.uint64))
    child, rng_ = lbvh.radix_tree(keys)
    want = _brute_children(keys)
    assert len(want) == n - 1
    for node, (l, r, lo, hi) in want.items():
        assert (child[node, 0], child[node, 1], rng_[node, 0], rng_[node, 1]) == (l, r, lo, hi)


def _check_tree(nodes, order, n):
    assert sorted(order.tolist()) == list(range(n))
    leaf = nodes["count"] > 0
    assert nodes["count"][leaf].sum() == n
    assert leaf.sum() == (len(nodes) + 1) // 2
    inner = np.flatnonzero(~leaf)
    lf = nodes["left_first"][inner]
    assert (lf > inner).all()  # parents before children
    for c in (lf, lf + 1):  # every child box inside its parent's
        assert (nodes["bmin"][c] >= nodes["bmin"][inner]).all()
        assert (nodes["bmax"][c] <= nodes["bmax"][inner]).all()
    assert (nodes["count"][leaf] <= lbvh.MAX_LEAF).all()


@pytest.mark.parametrize("spec", ["sphere", "plane:2048", "cow"])
def test_reference_tree_is_valid(spec):
    s = need_model(spec) if spec == "cow" else load_scene(spec)
    nodes, order, depth = lbvh.reference(s.triangles)
    _check_tree(nodes, order, s.n_triangles)
    assert bvh_stats(nodes)["depth_max"] == depth


def test_single_triangle_and_pairs():
    for n in (1, 2):
        tris = plane(2).triangles[:n]
        nodes, order, depth = lbvh.reference(tris)
        assert nodes["count"][0] == n  # collapsed to one leaf
        assert depth == 0


def test_plane_sah_matches_binned():
    from harness import bvh as bvhmod

    s = plane(8192)
    nodes, _, _ = lbvh.reference(s.triangles)
    assert bvh_stats(nodes)["sah_cost"] <= 1.10 * bvhmod.build(s, "binned").stats["sah_cost"]


def test_reference_traces_like_embree(reference):
    from harness.compare import compare
    from tracers.numba_cpu import NumbaBackend

    s = need_model("cow")
    nodes, order, _ = lbvh.reference(s.triangles)
    b = BVH(nodes, order, leaf_triangles(s.triangles, order), "lbvh", 0.0)
    r = compare(NumbaBackend(), reference, s, 160, 120, bvh=b)
    assert r["passed"], r["failures"]


@needs_gpu
@pytest.mark.parametrize("spec", ["sphere", "cow", "plane:32768"])
def test_gpu_build_equals_reference(spec):
    from tracers.cuda import to_device

    s = need_model(spec) if spec == "cow" else load_scene(spec)
    out = lbvh.build_device(to_device(s.triangles, "triangles"))
    nodes, order, depth = lbvh.reference(s.triangles)
    assert lbvh.to_host_nodes(out["nodes"]).tobytes() == nodes.tobytes()
    assert np.array_equal(out["tri_order"].get(), order)
    assert out["depth"] == depth
    st = lbvh.stats(out)
    assert st == pytest.approx(bvh_stats(nodes))


@needs_gpu
def test_gpu_build_as_host_bvh():
    s = load_scene("plane:2048")
    b = lbvh.build_lbvh(s)
    assert b.builder == "lbvh" and b.build_s > 0
    _check_tree(b.nodes, b.tri_order, s.n_triangles)
