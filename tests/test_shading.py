"""rtbench.core.shading: the parallel kernels give the numpy definition's output bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from rtbench.core import shading
from rtbench.core.camera import frame
from rtbench.core.scenes import load_scene, plane, sphere

from conftest import need_model


def _hits(scene, w=160, h=120):
    """A frame's primary rays and their hits (Embree's where it is here, else numba's)."""
    from rtbench import tracers
    name = "embree" if tracers.availability("embree") is None else "numba"
    b = tracers.get(name)
    cam = frame(scene, w, h)
    o, d = cam.rays(w, h)
    prep = b.prepare(scene)
    return cam, o, d, b.trace(prep, o, d), b, prep


@pytest.mark.parametrize("make", [lambda: sphere(), lambda: plane(512), lambda: need_model("cow"),
                                  lambda: need_model("stanford-bunny")], ids=["sphere", "plane", "cow", "bunny"])
def test_kernels_equal_numpy_bit_for_bit(make):
    scene = make()
    cam, o, d, h, b, prep = _hits(scene)
    args = (scene.triangles, cam.light, scene.ray_epsilon, o, d, h.t, h.tri)
    ref = shading.shadow_rays_numpy(*args)
    got = shading.shadow_rays(*args)
    assert len(ref[0]) > 0
    for r, g in zip(ref, got):
        assert r.dtype == g.dtype and r.shape == g.shape
        assert np.array_equal(r.view(np.uint8), g.view(np.uint8))  # bits, not values: -0.0, NaN
    occ = b.occluded(prep, got[1], got[2], got[3])
    w, hh = 160, 120
    img_ref = shading.compose_numpy(len(o), w, hh, scene.color, h.tri, ref[0], ref[4], occ)
    img = shading.compose(len(o), w, hh, scene.color, h.tri, got[0], got[4], occ)
    assert img.dtype == np.uint8 and img.shape == (hh, w, 3)
    assert np.array_equal(img, img_ref)
    b.close()


def test_no_hits_and_no_rays():
    tris = sphere().triangles
    o = np.zeros((5, 3), np.float32)
    d = np.tile(np.float32([0, 0, 1]), (5, 1))
    t = np.full(5, np.inf, np.float32)
    tri = np.full(5, -1, np.int32)
    idx, so, sd, st, ndl = shading.shadow_rays(tris, (0, 10, 0), 1e-4, o, d, t, tri)
    assert len(idx) == 0 and so.shape == (0, 3) and sd.shape == (0, 3)
    img = shading.compose(5, 5, 1, (1, 1, 1), tri, idx, ndl, np.zeros(0, bool))
    assert np.array_equal(img, shading.compose_numpy(5, 5, 1, (1, 1, 1), tri, idx, ndl, np.zeros(0, bool)))
    empty = shading.shadow_rays(tris, (0, 10, 0), 1e-4, o[:0], d[:0], t[:0], tri[:0])
    assert all(len(a) == 0 for a in empty)


def test_many_chunks_keep_ray_order():
    # More rays than one parallel chunk, hits scattered: the compacted shadow rays keep ray order.
    rng = np.random.default_rng(3)
    scene = load_scene("sphere")
    n = 3 * shading._CHUNK + 17
    cam = frame(scene, 64, 64)
    o = np.tile(np.float32(cam.position), (n, 1))
    d = rng.standard_normal((n, 3)).astype(np.float32)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    tri = np.where(rng.random(n) < 0.5, rng.integers(0, scene.n_triangles, n), -1).astype(np.int32)
    t = rng.random(n).astype(np.float32) * 3
    args = (scene.triangles, cam.light, scene.ray_epsilon, o, d, t, tri)
    for r, g in zip(shading.shadow_rays_numpy(*args), shading.shadow_rays(*args)):
        assert np.array_equal(r.view(np.uint8), g.view(np.uint8))
