"""BVH builders and the flattened layout: structure, bounds, statistics, build time, same hits."""

import time

import numpy as np
import pytest

from conftest import need_model
from rtbench.core import bvh
from rtbench.core.bvh.flatten import to_node4, to_thesis
from rtbench.core.bvh.layout import BVH_NODE, MAX_DEPTH, NODE4, THESIS_BOUNDS, THESIS_INFO, TRI_MT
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
        assert len(to_node4(b.nodes)) == 1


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
    n4 = to_node4(nodes)
    assert n4.dtype == NODE4 and len(n4) < int((nodes["count"] == 0).sum())
    # the 4-wide layout's leaf references are the binary tree's leaves, each once
    leaves = n4["child"][n4["child"] < 0]
    assert sorted((~leaves).tolist()) == sorted(nodes["left_first"][nodes["count"] > 0].tolist())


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


def _node4_trace(w4, tris, o, d):
    """A plain Python closest-hit walk of NODE4 nodes (the CPU check of to_node4)."""
    best = (np.inf, -1)
    stack = [0]
    inv = 1.0 / np.where(d == 0, 1e-30, d)
    while stack:
        ref = stack.pop()
        if ref < 0:
            k = ~ref
            while True:
                v0, e1, e2 = tris[k, :3], tris[k, 4:7], tris[k, 8:11]
                q = np.cross(d, e2)
                a = e1 @ q
                if a != 0:
                    s = o - v0
                    u, r = (s @ q) / a, np.cross(s, e1)
                    v, t = (d @ r) / a, (e2 @ r) / a
                    if u >= 0 and v >= 0 and u + v <= 1 and 0 < t < best[0]:
                        best = (t, k)
                if tris.view(np.uint32)[k, 3] & 0x80000000:
                    break
                k += 1
            continue
        nd = w4[ref]
        for j in range(4):
            lo = np.array([nd["lox"][j], nd["loy"][j], nd["loz"][j]])
            hi = np.array([nd["hix"][j], nd["hiy"][j], nd["hiz"][j]])
            with np.errstate(invalid="ignore"):
                t0, t1 = (lo - o) * inv, (hi - o) * inv
            tn, tf = np.nanmax(np.minimum(t0, t1)), np.nanmin(np.maximum(t0, t1))
            if np.isfinite(lo).all() and max(tn, 0) <= tf * (1 + 1e-6) and tn < best[0]:
                stack.append(int(nd["child"][j]))
    return best


@pytest.mark.parametrize("spec", ["sphere", "plane:32"])
def test_node4_conversion_traces_like_binary(spec):
    from rtbench.core.scenes import load_scene
    from rtbench.tracers.numba_cpu import NumbaBackend

    s = load_scene(spec)
    b = bvh.build(s)
    w4 = to_node4(b.nodes)
    tris = b.tri_array().copy()
    for leaf in np.flatnonzero(b.nodes["count"] > 0):  # the last-in-leaf flags, as mark_leaf_ends
        last = b.nodes["left_first"][leaf] + b.nodes["count"][leaf] - 1
        tris.view(np.uint32)[last, 3] |= 0x80000000
    cam = frame(s, 16, 12)
    o, d = cam.rays(16, 12)
    nb = NumbaBackend()
    ref = nb.trace(nb.prepare(s, bvh=b), o, d)
    for i in range(0, len(o), 7):
        t, k = _node4_trace(w4, tris, o[i].astype(np.float64), d[i].astype(np.float64))
        assert (k >= 0) == (ref.tri[i] >= 0)
        if k >= 0:
            assert b.tri_order[k] == ref.tri[i] and t == pytest.approx(ref.t[i], rel=1e-4)


def test_node4_root_leaf():
    b = bvh.build(plane(2))
    w = to_node4(b.nodes)
    assert len(w) == 1 and w["child"][0, 0] == ~0 and np.isinf(w["lox"][0, 1:]).all()


# ---- every layout's CUDA mirror: the static_asserts of tracers/cuda/*.cu(h) against the dtypes

_ASSERT_SIZE = r'static_assert\(sizeof\((\w+)\) == (\d+), "rtbench\.core\.bvh\.layout\.(\w+)"\);'
_ASSERT_OFFSET = r'static_assert\(__builtin_offsetof\((\w+), (\w+)\) == (\d+), "rtbench\.core\.bvh\.layout\.(\w+)"\);'


def _cuda_asserts():
    import re
    from pathlib import Path

    import rtbench.tracers.cuda as cu

    sizes, offsets = {}, {}
    for f in sorted(Path(cu.__file__).parent.glob("*.cu*")):
        text = f.read_text(encoding="utf-8")
        for struct, n, dtype in re.findall(_ASSERT_SIZE, text):
            sizes[dtype] = (struct, int(n), f.name)
        for struct, field, n, dtype in re.findall(_ASSERT_OFFSET, text):
            offsets.setdefault(dtype, {})[field] = int(n)
    return sizes, offsets


def test_every_cuda_mirror_matches_its_dtype():
    """Each static_assert names a dtype of rtbench.core.bvh.layout: its size and every field
    offset are the dtype's (nvcc/NVRTC check the struct against the same numbers)."""
    from rtbench.core.bvh import layout

    sizes, offsets = _cuda_asserts()
    assert {"BVH_NODE", "NODE4", "TRI_VERTS", "THESIS_BOUNDS", "THESIS_INFO"} <= set(sizes)
    for name, (struct, n, where) in sizes.items():
        dt = getattr(layout, name)
        assert dt.itemsize == n, f"{where}: sizeof({struct}) {n}, layout.{name} {dt.itemsize}"
        if name in offsets:  # a struct with named fields: every field, at the dtype's offset
            assert offsets[name] == {f: dt.fields[f][1] for f in dt.names}, (where, struct)
    # every layout the GPU reads has a mirror (TRI_MT is numba's only)
    gpu = {n for n in dir(layout) if isinstance(getattr(layout, n), np.dtype)} - {"TRI_MT"}
    assert gpu <= set(sizes), gpu - set(sizes)
