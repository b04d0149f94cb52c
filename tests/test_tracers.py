"""Every backend against Embree and against brute force; the Hits/Frame contract; determinism.

The ``backend`` fixture (conftest.py) runs each test on numba and on every GPU backend that can
run here; the others are skipped with their reason.
"""

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from rtbench import tracers
from conftest import check_against_brute, need_model, prepare
from rtbench.core import bvh
from rtbench.core.camera import frame
from rtbench.core.compare import THRESHOLDS, compare
from rtbench.core.errors import RtbenchError
from rtbench.core.scenes import from_arrays, load_scene, plane, sphere

COMPARE_SCENES = ["sphere", "cow", "stanford-bunny", "plane:32768"]


@pytest.mark.parametrize("spec", COMPARE_SCENES)
def test_agrees_with_embree(backend, reference, spec):
    scene = need_model(spec) if spec in ("cow", "stanford-bunny") else load_scene(spec)
    b = None if backend.own_bvh else bvh.build(scene)
    res = compare(backend, reference, scene, 640, 480, bvh=b, repeats=1)
    print({k: res[k] for k in ("hit_agreement", "triangle_agreement", "t_rel_err_p99", "shadow_agreement",
                               "image_psnr_db")})
    assert res["rays"] == 640 * 480
    assert res["hit_agreement"] >= THRESHOLDS["hit_agreement"]
    assert res["t_rel_err_p99"] <= THRESHOLDS["t_rel_err_p99"]
    assert res["shadow_agreement"] >= THRESHOLDS["shadow_agreement"]
    assert res["passed"], res["failures"]


def test_registry_lists_and_explains():
    assert tracers.names()[0] == "embree" and "numba" in tracers.names()
    for n in tracers.names():
        why = tracers.availability(n)
        assert why is None or (isinstance(why, str) and why)
    with pytest.raises(RtbenchError, match="valid: embree, embree-embreex, numba"):
        tracers.get("nope")


# --- the Hits contract -------------------------------------------------------------------------

def test_hits_contract(backend):
    s = sphere()
    prep = prepare(backend, s)
    o = np.array([[0, 0, 5], [0, 0, 5], [0, 0, 5], [0, 5, 0]], np.float32)
    d = np.array([[0, 0, -1], [0, 0, 1], [0, 0.7071068, -0.7071068], [0, -1, 0]], np.float32)
    h = backend.trace(prep, o, d)
    assert h.t.dtype == np.float32 and h.tri.dtype == np.int32 and len(h.t) == 4
    assert h.tri[0] >= 0 and h.t[0] == pytest.approx(4.0, abs=0.03)  # front of the unit sphere
    assert h.tri[1] == -1 and np.isinf(h.t[1])  # pointing away
    assert h.tri[2] == -1 and np.isinf(h.t[2])  # passing beside it
    assert h.tri[3] >= 0 and h.t[3] == pytest.approx(4.0, abs=0.03)
    # tmax cuts the ray short: nothing closer than 3.9
    h2 = backend.trace(prep, o[:1], d[:1], np.full(1, 3.9, np.float32))
    assert h2.tri[0] == -1
    occ = backend.occluded(prep, o[[0, 0, 1]], d[[0, 0, 1]], np.array([3.9, 4.1, 100], np.float32))
    assert occ.dtype == bool and occ.tolist() == [False, True, False]
    if backend.kind == "gpu":  # the peers experiment times shadow rays by this, not by the wall clock
        assert getattr(backend, "last_occluded_ms", None) is not None and backend.last_occluded_ms >= 0
    # from inside, the closest hit is the shell at distance ~1 in every direction
    hi = backend.trace(prep, np.zeros((3, 3), np.float32), np.eye(3, dtype=np.float32))
    assert (hi.tri >= 0).all() and np.allclose(hi.t, 1.0, atol=0.03)


def test_frame_contract(backend):
    s = sphere()
    prep = prepare(backend, s)
    w, h = 64, 48
    fr = backend.render(prep, frame(s, w, h), w, h)
    assert fr.image.shape == (h, w, 3) and fr.image.dtype == np.uint8
    assert fr.timings["frame_ms"] > 0
    assert fr.rays >= w * h
    assert len(np.unique(fr.image.reshape(-1, 3), axis=0)) > 10  # shaded, not flat


# --- determinism ---------------------------------------------------------------------------------

@pytest.mark.parametrize("spec", ["sphere", "cow"])
def test_identical_twice(backend, spec):
    s = need_model(spec) if spec == "cow" else sphere()
    prep = prepare(backend, s)
    w, h = 320, 240
    cam = frame(s, w, h)
    a = backend.render(prep, cam, w, h)
    b = backend.render(prep, cam, w, h)
    assert a.image.tobytes() == b.image.tobytes()
    assert a.rays == b.rays
    # a freshly prepared scene gives the same bytes too
    c = backend.render(prepare(backend, s), cam, w, h)
    assert a.image.tobytes() == c.image.tobytes()
    o, d = cam.rays(w, h)
    h1, h2 = backend.trace(prep, o, d), backend.trace(prep, o, d)
    assert h1.t.tobytes() == h2.t.tobytes() and h1.tri.tobytes() == h2.tri.tobytes()


def test_split_frame_reassembles(backend):
    s = sphere()
    prep = prepare(backend, s)
    w, h = 96, 64
    cam = frame(s, w, h)
    full = backend.render(prep, cam, w, h).image
    parts = [backend.render(prep, cam, w, h, rows=r).image for r in ((0, 20), (20, 21), (21, 64))]
    assert np.concatenate(parts).tobytes() == full.tobytes()


def test_reference_render_matches_numba_closely(reference, numba_backend):
    s = sphere()
    w, h = 128, 96
    cam = frame(s, w, h)
    a = reference.render(prepare(reference, s), cam, w, h).image
    b = numba_backend.render(prepare(numba_backend, s), cam, w, h).image
    assert (np.abs(a.astype(int) - b).max(axis=2) > 1).mean() < 1e-3


# --- property: any triangle soup, any rays: traversal == brute force -----------------------------

coords = st.floats(-1, 1, width=32, allow_nan=False, allow_subnormal=False)
soups = st.integers(1, 24).flatmap(lambda n: arrays(np.float32, (n, 3, 3), elements=coords))
unit = st.floats(0, 1, allow_nan=False)


@st.composite
def soup_and_rays(draw):
    """A soup and rays: most aimed at a point of one of its triangles (so that they hit,
    edges and corners included), the rest in any direction."""
    tris = draw(soups)
    n = draw(st.integers(1, 24))
    o = draw(arrays(np.float32, (n, 3), elements=st.floats(-2, 2, width=32, allow_subnormal=False)))
    d = draw(arrays(np.float32, (n, 3), elements=coords)).astype(np.float64)
    for i in range(n):
        if draw(st.booleans()) or draw(st.booleans()):
            k = draw(st.integers(0, len(tris) - 1))
            a, b = draw(unit), draw(unit)
            if a + b > 1:
                a, b = 1 - a, 1 - b
            t = tris[k].astype(np.float64)
            d[i] = t[0] + a * (t[1] - t[0]) + b * (t[2] - t[0]) - o[i]
    return tris, (o, d)


PROPERTY = settings(max_examples=60, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


def soup_scene(tris):
    n = len(tris)
    try:
        return from_arrays("soup", tris.reshape(-1, 3), np.arange(3 * n).reshape(n, 3))
    except RtbenchError:
        assume(False)


def unit_rays(o, d):
    nrm = np.linalg.norm(d.astype(np.float64), axis=1)
    assume(np.isfinite(nrm).all())
    assume((nrm > 0.1).all())
    return o, (d / nrm[:, None]).astype(np.float32)


@pytest.mark.parametrize("builder", ["binned", "thesis"])
def test_soup_matches_brute_force(backend, builder):
    @PROPERTY
    @given(soup_and_rays())
    def run(case):
        tris, rays = case
        s = soup_scene(tris)
        o, d = unit_rays(*rays)
        hits = backend.trace(prepare(backend, s, builder), o, d)
        check_against_brute(hits, s.triangles, o, d)

    run()


def test_reference_soup_matches_brute_force(reference):
    @PROPERTY
    @given(soup_and_rays())
    def run(case):
        tris, rays = case
        s = soup_scene(tris)
        o, d = unit_rays(*rays)
        check_against_brute(reference.trace(reference.prepare(s), o, d), s.triangles, o, d)

    run()


def test_big_soup_random_rays(backend):
    """A larger soup (deep BVH) with many rays, seeded: same answer as brute force."""
    rng = np.random.default_rng(7)
    c = rng.uniform(-1, 1, (3000, 1, 3))
    tris = (c + rng.normal(0, 0.05, (3000, 3, 3))).astype(np.float32)
    s = soup_scene(tris)
    o = rng.uniform(-1.5, 1.5, (300, 3)).astype(np.float32)
    d = rng.normal(size=(300, 3))
    d = (d / np.linalg.norm(d, axis=1)[:, None]).astype(np.float32)
    for builder in ("binned", "thesis"):
        check_against_brute(backend.trace(prepare(backend, s, builder), o, d), s.triangles, o, d)


def test_plane_grazing_and_flat_box(backend):
    """The plane's BVH boxes are flat (zero height): rays must still find it."""
    s = plane(512)
    prep = prepare(backend, s)
    rng = np.random.default_rng(3)
    xz = rng.uniform(-0.99, 0.99, (500, 2))
    target = np.stack([xz[:, 0], np.zeros(500), xz[:, 1]], axis=1)
    o = target + np.array([0.3, 2.0, -0.2])
    d = target - o
    d /= np.linalg.norm(d, axis=1)[:, None]
    h = backend.trace(prep, o.astype(np.float32), d.astype(np.float32))
    assert (h.tri >= 0).all()


def test_registry_warms_what_declares_it(monkeypatch):
    """tracers.get() calls warm_up() on a backend that declares warm_when_made, and only then."""
    from rtbench.tracers.base import Backend

    class Cold(Backend):
        calls: list = []

        def warm_up(self):
            self.calls.append(type(self).__name__)

    class Warm(Cold):
        warm_when_made = True

    monkeypatch.setitem(tracers._cache, "cold-x", (Cold, None))
    monkeypatch.setitem(tracers._cache, "warm-x", (Warm, None))
    tracers.get("cold-x"), tracers.get("warm-x")
    assert Cold.calls == ["Warm"]


def test_registry_leaves_a_backend_only_asked_about_cold(monkeypatch):
    """tracers.get(name, warm=False) (rtbench backends) makes the backend without its warm-up."""
    from rtbench.tracers.base import Backend

    class Warm(Backend):
        warm_when_made = True
        calls: list = []

        def warm_up(self):
            self.calls.append(1)

    monkeypatch.setitem(tracers._cache, "warm-y", (Warm, None))
    tracers.get("warm-y", warm=False)
    assert Warm.calls == []
    tracers.get("warm-y")
    assert Warm.calls == [1]
