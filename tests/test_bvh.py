"""BVH builders and the flattened layout: structure, bounds, statistics, build time, same hits."""

import time

import numpy as np
import pytest

from conftest import need_model
from rtbench.core import bvh
from rtbench.core.bvh.flatten import to_node64, to_thesis
from rtbench.core.bvh.layout import BVH_NODE, MAX_DEPTH, NODE64, THESIS_BOUNDS, THESIS_INFO, TRI_MT
from rtbench.core.camera import frame
from rtbench.core.errors import RtbenchError
from rtbench.core.scenes import plane, sphere

BUILDERS = ["binned", "thesis"]


def check_structure(scene, b):
    nodes = b.nodes
    assert nodes.dtype == BVH_NODE and nodes.dtype.itemsize == 32
    leaf = nodes["count"] > 0
    # every triangle sits in exactly one leaf, and leaves tile tri_order
    spans = sorted((int(n["left_first"]), int(n["count"])) for n in nodes[leaf])
    pos = 0
    for first, cnt in spans:
        assert first == pos
        pos += cnt
    assert pos == scene.n_triangles
    assert sorted(b.tri_order.tolist()) == list(range(scene.n_triangles))
    tris = scene.triangles
    # a leaf's box holds its triangles, an inner box its children
    for i in np.flatnonzero(leaf):
        f, c = nodes["left_first"][i], nodes["count"][i]
        t = tris[b.tri_order[f:f + c]].reshape(-1, 3)
        assert (t >= nodes["bmin"][i]).all() and (t <= nodes["bmax"][i]).all()
    inner = np.flatnonzero(~leaf)
    lc = nodes["left_first"][inner]
    for c in (lc, lc + 1):
        assert (c > inner).all(), "children come after their parent"
        assert (nodes["bmin"][c] >= nodes["bmin"][inner]).all()
        assert (nodes["bmax"][c] <= nodes["bmax"][inner]).all()
    # the leaf-ordered Moeller-Trumbore records
    assert b.tris.dtype == TRI_MT and b.tris.dtype.itemsize == 48
    ta = b.tri_array()
    assert np.array_equal(ta[:, :3], tris[b.tri_order, 0])
    assert np.array_equal(ta[:, 3].view(np.int32), b.tri_order)
    assert np.array_equal(ta[:, 4:7], tris[b.tri_order, 1] - tris[b.tri_order, 0])
    s = b.stats
    assert s["nodes"] == len(nodes) and s["leaves"] == int(leaf.sum())
    assert s["depth_max"] <= MAX_DEPTH
    assert 1 <= s["leaf_size_min"] <= s["leaf_size_mean"] <= s["leaf_size_max"]
    assert s["sah_cost"] > 0 and s["bytes"] == 32 * len(nodes)


@pytest.mark.parametrize("builder", BUILDERS)
@pytest.mark.parametrize("scene", [plane(8), plane(2048), sphere(), "cow"], ids=["plane8", "plane2048", "sphere", "cow"])
def test_structure(builder, scene):
    scene = need_model(scene) if isinstance(scene, str) else scene
    b = bvh.build(scene, builder)
    assert b.builder == builder and b.build_s >= 0
    check_structure(scene, b)


def test_single_triangle():
    from rtbench.core.scenes import from_arrays

    s = from_arrays("one", [[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    for builder in BUILDERS:
        b = bvh.build(s, builder)
        assert len(b.nodes) == 1 and b.nodes["count"][0] == 1
        assert len(to_node64(b.nodes)) == 1


def test_thesis_leaves_below_four():
    b = bvh.build(sphere(), "thesis")
    # Listing 4.3: a node with fewer than 4 triangles is always a leaf
    inner = b.nodes["count"] == 0
    lc = b.nodes["left_first"][inner]
    sizes = np.zeros(len(b.nodes), np.int64)
    for i in range(len(b.nodes) - 1, -1, -1):
        n = b.nodes[i]
        sizes[i] = n["count"] if n["count"] > 0 else sizes[n["left_first"]] + sizes[n["left_first"] + 1]
    assert (sizes[np.flatnonzero(inner)] >= 4).all()
    assert len(lc) > 0


def test_binned_beats_or_matches_sah_of_thesis_on_cow():
    s = need_model("cow")
    a, b = bvh.build(s, "binned").stats, bvh.build(s, "thesis").stats
    # the thesis sweeps every split, so its SAH is no worse than 32 bins by much
    assert b["sah_cost"] <= a["sah_cost"] * 1.2


def test_unknown_builder():
    with pytest.raises(RtbenchError, match="binned, thesis"):
        bvh.build(sphere(), "octree")


def test_derived_layouts():
    b = bvh.build(sphere())
    nodes = b.nodes
    tb, ti = to_thesis(nodes)
    assert tb.dtype == THESIS_BOUNDS and ti.dtype == THESIS_INFO and len(tb) == len(nodes)
    assert np.allclose(tb["center"][:, :3], 0.5 * (nodes["bmin"] + nodes["bmax"]))
    n64 = to_node64(nodes)
    assert n64.dtype == NODE64 and len(n64) == int((nodes["count"] == 0).sum())
    # leaf children of the 64-byte layout still cover every triangle once
    ch = n64["child"]
    total = sum(int(ch[i, 2 + j]) for i in range(len(n64)) for j in (0, 1) if ch[i, 2 + j] > 0)
    assert total == len(b.tri_order)


def _warm():
    tiny = plane(32)
    bvh.build(tiny, "thesis")
    bvh.build(tiny, "binned")


def test_thesis_builds_bunny_fast():
    s = need_model("stanford-bunny")
    _warm()  # numba compiles (or loads its cache) on first use; that is not build time
    t0 = time.perf_counter()
    b = bvh.build(s, "thesis")
    wall = time.perf_counter() - t0
    print(f"thesis builder, bunny {s.n_triangles} triangles: {b.build_s:.2f} s (wall with flatten {wall:.2f} s)")
    assert b.build_s < 10.0


def test_binned_builds_two_million_fast():
    s = plane(2_000_000)
    _warm()
    t0 = time.perf_counter()
    b = bvh.build(s, "binned")
    wall = time.perf_counter() - t0
    print(f"binned builder, plane:2000000: {b.build_s:.2f} s (wall with flatten {wall:.2f} s)")
    assert b.build_s < 20.0
    assert b.stats["depth_max"] <= MAX_DEPTH


@pytest.mark.parametrize("scene", ["cow", "stanford-bunny"])
def test_either_bvh_same_hits(scene, numba_backend):
    s = need_model(scene)
    w, h = 160, 120
    o, d = frame(s, w, h).rays(w, h)
    hits = [numba_backend.trace(numba_backend.prepare(s, bvh=bvh.build(s, k)), o, d) for k in BUILDERS]
    a, b = hits
    assert np.array_equal(a.tri >= 0, b.tri >= 0)
    same = a.tri == b.tri
    # a different triangle only where two triangles share the hit point (an edge): same t
    assert same.mean() > 0.999
    assert np.allclose(a.t[~same], b.t[~same], rtol=1e-5)
    assert np.array_equal(a.t[same], b.t[same])


def test_build_time_excludes_compilation():
    """The first build in a process must not time numba's compile (or cache load): the peers
    experiment once reported 6.8 s to build the 720-triangle sphere."""
    import subprocess
    import sys
    from pathlib import Path

    code = ("from rtbench.core.scenes import sphere; from rtbench.core import bvh; "
            "print(max(bvh.build(sphere(), b).build_s for b in ('binned', 'thesis')))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       cwd=Path(__file__).resolve().parents[1], timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert float(r.stdout.strip()) < 0.5
