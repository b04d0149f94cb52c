"""Numerical edge cases (issue 7): watertightness, shadow offset at any scale and distance,
degenerate triangles, rays parallel to faces, axis-aligned rays starting on box faces."""

import numpy as np
import pytest

from rtbench import tracers
from conftest import check_against_brute, need_model, prepare
from rtbench.core import numerics, shading
from rtbench.core.camera import AMBIENT, BACKGROUND, frame
from rtbench.core.scenes import Scene, from_arrays, plane, sphere

W, H = 320, 240


# --- watertightness ------------------------------------------------------------------------------

def leaks(backend, scene):
    """(leaks, rays): rays through the surface (not aimed at a silhouette) that got past it."""
    return numerics.leaks(backend, prepare(backend, scene), scene)


def test_edge_rays_skip_what_need_not_hit():
    """Boundary edges, unused vertices and silhouettes are not counted as rays that must hit."""
    s = sphere()
    o, d, dist, through = numerics.edge_and_vertex_rays(s)
    assert through.mean() > 0.99  # a closed mesh: only silhouette rays drop out
    extra = np.concatenate([s.vertices, [[5, 5, 5]]]).astype(np.float32)  # a vertex no face uses
    half = from_arrays("half", extra, s.faces[: len(s.faces) // 2])  # an open bowl
    o2, _, _, through2 = numerics.edge_and_vertex_rays(half)
    assert not through2[-1]  # the unused vertex
    assert through2.mean() < through.mean()  # the rim's edges and vertices
    assert numerics.leaks(tracers.get("numba"), tracers.get("numba").prepare(half), half)[0] == 0


# Ours must not leak at all. The thesis reproduction keeps Listing 4.2's plain edge tests and
# the peers (Warp, OptiX) are theirs: their leaks are measured and recorded, not fixed.
MUST_BE_WATERTIGHT = {"numba", "cuda"}


@pytest.mark.parametrize("spec", ["sphere", "cow"])
def test_watertight(backend, spec, record_property):
    s = need_model(spec) if spec == "cow" else sphere()
    n, total = leaks(backend, s)
    record_property(f"leaks_{spec}", n)
    print(f"{backend.name} {spec}: {n} of {total} rays at shared edges and vertices leaked")
    if backend.name in MUST_BE_WATERTIGHT:
        assert n == 0
    else:
        assert n <= 0.2 * total  # plain Moeller-Trumbore in float32 leaks about 10% of them


@pytest.mark.parametrize("spec", ["sphere", "cow"])
def test_reference_leaks_measured(reference, spec, record_property):
    """Embree (a peer, not ours to fix) is measured: its leak count is printed and recorded."""
    s = need_model(spec) if spec == "cow" else sphere()
    n, total = leaks(reference, s)
    record_property(f"leaks_{spec}", n)
    print(f"embree {spec}: {n} of {total} rays at shared edges and vertices leaked")
    assert n <= 0.01 * total


# --- shadow offset at any scale ------------------------------------------------------------------

def classify(scene, img):
    """Per pixel: 0 background, 1 unlit (ambient only: in shadow or facing away), 2 lit."""
    bg = shading.to_uint8(np.array(BACKGROUND, np.float32))
    dark = shading.to_uint8(np.float32(AMBIENT) * np.array(scene.color, np.float32))
    c = np.full(img.shape[:2], 2)
    c[(img == bg).all(axis=2)] = 0
    c[(img == dark).all(axis=2)] = 1
    return c


def differences(backend, base_scene, scene):
    a = backend.render(prepare(backend, base_scene), frame(base_scene, W, H), W, H).image
    b = backend.render(prepare(backend, scene), frame(scene, W, H), W, H).image
    ca, cb = classify(base_scene, a), classify(scene, b)
    return {
        "differ": int((np.abs(a.astype(int) - b).max(axis=2) > 2).sum()),
        "acne": int(((ca == 2) & (cb == 1)).sum()),  # lit at unit scale, dark here
        "missing_shadow": int(((ca == 1) & (cb == 2)).sum()),
        "silhouette": int(((ca == 0) != (cb == 0)).sum()),
    }


SCALES = [(1e-4, (0, 0, 0)), (1e-3, (0, 0, 0)), (1e4, (0, 0, 0)), (1e5, (0, 0, 0)),
          (1e4, (1e5, 0, 0)), (1e5, (1e5, -1e5, 1e5))]


@pytest.mark.parametrize("scale,offset", SCALES, ids=[f"{k:g}@{o[0]:g}" for k, o in SCALES])
def test_same_image_at_any_scale(backend, cow, scale, offset, record_property):
    diff = differences(backend, cow, cow.transformed(scale, offset))
    record_property("pixels", diff)
    print(backend.name, scale, offset, diff)
    # a few pixels on triangle edges and silhouettes may flip with rounding; nothing else
    assert diff["differ"] <= 1e-4 * W * H
    assert diff["acne"] <= 1e-4 * W * H and diff["missing_shadow"] <= 1e-4 * W * H


def test_unit_cow_far_from_origin(backend, cow, record_property):
    """The unit cow (10 units long) moved to 1e5: float32 spacing there is 1/128, so the
    mesh is compared with the very same (snapped) mesh at the origin. What differs is the
    rays' rounding far out: sub-pixel shifts at edges, and a shadow offset that must beat it."""
    off = np.array([1e5, 5e4, -1e5])
    far = cow.transformed(1.0, tuple(off))
    same = Scene("snapped", (far.vertices.astype(np.float64) - off).astype(np.float32), far.faces, far.color)
    assert np.array_equal((same.vertices.astype(np.float64) + off).astype(np.float32), far.vertices)
    diff = differences(backend, same, far)
    record_property("pixels", diff)
    print(backend.name, "unit cow at 1e5:", diff)
    assert diff["acne"] <= 1e-3 * W * H  # measured ~3e-4 with 2 ulps of offset, ~1e-2 with 0.25
    assert diff["missing_shadow"] <= 3e-3 * W * H  # measured ~2e-3; 8 ulps of offset gave 4e-3
    assert diff["silhouette"] <= 1e-3 * W * H


def test_epsilon_beats_float32_spacing():
    s = need_model("cow")
    for k, off in SCALES + [(1.0, (1e5, 0, 0)), (1.0, (1e6, 0, 0))]:
        t = s.transformed(k, off)
        far = float(np.abs(t.vertices).max())
        assert t.ray_epsilon >= 2 * np.spacing(np.float32(far)), (k, off)
        lo, hi = t.bounds
        assert t.ray_epsilon <= 2e-4 * float(np.linalg.norm(hi - lo)) + 4 * np.spacing(np.float32(far))


# --- degenerate triangles, parallel rays, box faces ----------------------------------------------

def cube():
    v = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], np.float32)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    f = [(a, b, c) for a, b, c, d in quads] + [(a, c, d) for a, b, c, d in quads]
    return from_arrays("cube", v, np.array(f))


def test_degenerate_triangles_never_hit(backend):
    good = [[-1, -1, 0], [1, -1, 0], [0, 1, 0]]
    degenerate = [
        [[-1, 0, 0.5], [1, 0, 0.5], [0, 0, 0.5]],  # collinear, in front of the good one
        [[0, 0, 0.3], [0, 0, 0.3], [0.5, 0.5, 0.3]],  # two corners equal
        [[0.1, 0.1, 0.2]] * 3,  # a point
        [[0, -1, 0.4], [0, 1, 0.4], [0, 0.5, 0.4]],  # collinear along y
    ]
    tris = np.array([good] + degenerate, np.float32)
    s = from_arrays("degenerate", tris.reshape(-1, 3), np.arange(15).reshape(5, 3))
    ys, xs = np.meshgrid(np.linspace(-0.9, 0.5, 15), np.linspace(-0.5, 0.5, 15))
    o = np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, 2.0)], axis=1).astype(np.float32)
    o = np.concatenate([o, [[0, 0, 2], [0.1, 0.1, 2], [0, 0.5, 2]]]).astype(np.float32)  # through the degenerate
    d = np.tile(np.array([0, 0, -1], np.float32), (len(o), 1))
    h = backend.trace(prepare(backend, s), o, d)
    assert not np.isnan(h.t).any()
    assert set(h.tri.tolist()) <= {-1, 0}, "only the real triangle is ever hit"
    assert (h.tri[-3:] == 0).all() and np.allclose(h.t[h.tri == 0], 2.0)
    check_against_brute(h, s.triangles, o, d)


def test_rays_parallel_to_faces(backend):
    s = cube()
    prep = prepare(backend, s)
    y = np.linspace(-0.9, 0.9, 7)
    # inside the cube, parallel to four faces and perpendicular to the other two: hit x = +1
    yy, zz = np.meshgrid(y, y)
    o = np.stack([np.zeros(yy.size), yy.ravel(), zz.ravel()], axis=1).astype(np.float32)
    d = np.tile(np.float32([1, 0, 0]), (len(o), 1))
    h = backend.trace(prep, o, d)
    assert (h.tri >= 0).all() and np.allclose(h.t, 1.0, atol=1e-6)
    # in the plane of the plane scene: parallel to every triangle, never a hit, never NaN
    p = prepare(backend, plane(512))
    o2 = np.array([[-2, 0, z] for z in np.linspace(-0.9, 0.9, 9)], np.float32)
    h2 = backend.trace(p, o2, np.tile(np.float32([1, 0, 0]), (9, 1)))
    assert not np.isnan(h2.t).any()
    # just above it and parallel: a clean miss
    h3 = backend.trace(p, o2 + np.float32([0, 1e-3, 0]), np.tile(np.float32([1, 0, 0]), (9, 1)))
    assert (h3.tri == -1).all() and np.isinf(h3.t).all()


def test_axis_aligned_rays_from_box_faces(backend):
    """Origins exactly on the BVH's box faces (the cube's own faces and the plane's flat box),
    directions along the axes with +0 and -0 in the other components: the slab test must not
    produce NaN (0 * inf) or lose the box."""
    s = cube()
    prep = prepare(backend, s)
    g = np.float32([-1, -0.5, 0, 0.5, 1])
    pts, dirs = [], []
    for axis in range(3):
        for side in (-1.0, 1.0):
            for a in g:
                for b in g:
                    p = np.zeros(3, np.float32)
                    p[axis] = side
                    p[(axis + 1) % 3], p[(axis + 2) % 3] = a, b
                    for sign0 in (0.0, -0.0):
                        dd = np.full(3, sign0, np.float32)
                        dd[axis] = -side  # into the cube
                        pts.append(p.copy())
                        dirs.append(dd)
    o, d = np.array(pts), np.array(dirs)
    h = backend.trace(prep, o, d)
    assert not np.isnan(h.t).any()
    interior = (np.abs(o) < 1).sum(axis=1) == 2  # not on a cube edge
    far_hit = np.isclose(h.t, 2.0, atol=1e-5)
    self_hit = (h.t >= 0) & (h.t < 1e-5)
    assert (far_hit | self_hit)[interior].all(), "from a face, inward: the opposite face (or its own at t~0)"
    check_against_brute(h, s.triangles, o, d)
    # the plane's root box has zero height: start on it from below and above, straight up/down
    p = prepare(backend, plane(128))
    xz = np.float32([-0.7, -0.3, 0.1, 0.55])
    o = np.array([[x, yy, z] for x in xz for z in xz for yy in (-1.0, 1.0)], np.float32)
    d = np.zeros_like(o)
    d[:, 1] = -np.sign(o[:, 1])
    h = backend.trace(p, o, d)
    assert (h.tri >= 0).all() and np.allclose(h.t, 1.0)


def test_occlusion_tmax_edges(backend):
    """A shadow ray that ends exactly on a surface or just before it is not blocked by it."""
    s = cube()
    prep = prepare(backend, s)
    o = np.zeros((3, 3), np.float32)
    d = np.tile(np.float32([0, 1, 0]), (3, 1))
    occ = backend.occluded(prep, o, d, np.float32([0.5, 0.999, 1.001]))
    assert occ.tolist() == [False, False, True]
