"""The Listing 4.1 camera: validation, unit rays, framing, determinism."""

import numpy as np
import pytest

from rtbench.core.camera import MAX_PIXELS, check_resolution, frame
from rtbench.core.errors import RtbenchError
from rtbench.core.scenes import plane, sphere


@pytest.mark.parametrize("w,h", [(0, 480), (640, 0), (-1, 480), (640, -5), ("x", 480), ("1.5", 2), (None, 3),
                                 (MAX_PIXELS, 2), (10**6, 10**6)])
def test_bad_resolutions(w, h):
    with pytest.raises(RtbenchError, match="resolution"):
        check_resolution(w, h)


def test_good_resolution():
    assert check_resolution("640", 480) == (640, 480)
    assert check_resolution(1, 1) == (1, 1)


@pytest.mark.parametrize("scene", [sphere(), plane(128), sphere().transformed(1e-4, (1e5, 0, 0))],
                         ids=["sphere", "plane", "small-far"])
def test_rays_unit_and_framed(scene):
    w, h = 64, 48
    cam = frame(scene, w, h)
    o, d = cam.rays(w, h)
    assert o.shape == d.shape == (w * h, 3) and o.dtype == d.dtype == np.float32
    assert np.allclose(np.linalg.norm(d.astype(np.float64), axis=1), 1, atol=1e-6)
    assert (o == o[0]).all(), "a pinhole camera: one origin"
    lo, hi = (b.astype(np.float64) for b in scene.bounds)
    c = 0.5 * (lo + hi)
    # the centre of the scene lies between the central pixels' rays
    to_c = (c - o[0].astype(np.float64)) / np.linalg.norm(c - o[0])
    best = np.max(d.astype(np.float64) @ to_c)
    assert best > np.cos(np.radians(2.0))
    # every vertex is in front of the camera and inside the field of view
    pts = scene.vertices.astype(np.float64) - o[0]
    corners = d.reshape(h, w, 3)[[0, 0, -1, -1], [0, -1, 0, -1]].astype(np.float64)
    cosfov = min(corners @ to_c)
    cosp = (pts @ to_c) / np.linalg.norm(pts, axis=1)
    assert (cosp > cosfov).all()
    # the light is above the scene
    assert cam.light[1] > hi[1]


def test_rays_deterministic_and_params():
    s = sphere()
    cam = frame(s, 33, 17)
    o1, d1 = cam.rays(33, 17)
    o2, d2 = frame(s, 33, 17).rays(33, 17)
    assert np.array_equal(d1, d2) and np.array_equal(o1, o2)
    p = cam.params()
    assert p.dtype == np.float32 and p.shape == (20,)
    assert tuple(p[:3]) == tuple(np.float32(cam.position))


def test_first_ray_is_top_left():
    s = sphere()
    cam = frame(s, 40, 30)
    _, d = cam.rays(40, 30)
    d = d.reshape(30, 40, 3)
    right = np.array(cam.x_direction)
    down = np.array(cam.y_direction)
    assert d[0, -1] @ right > d[0, 0] @ right  # x grows to the right
    assert d[-1, 0] @ down > d[0, 0] @ down  # rows go down


@pytest.mark.parametrize("w, h", [(1, 1), (33, 17), (640, 480), (1920, 1080), (7, 4097)])
def test_rays_kernel_is_the_numpy_definition_bit_for_bit(w, h):
    for s in (sphere(), plane(8)):
        cam = frame(s, w, h)
        o, d = cam.rays(w, h)
        o_ref, d_ref = cam.rays_numpy(w, h)
        assert o.dtype == d.dtype == np.float32 and d.shape == (w * h, 3) and d.flags.c_contiguous
        assert np.array_equal(o.view(np.uint32), o_ref.view(np.uint32))
        assert np.array_equal(d.view(np.uint32), d_ref.view(np.uint32))
