"""Generated families (rtbench.core.scenes.families): grid:MODEL:NxM and soup:N."""

import hashlib
import time

import numpy as np
import pytest

from conftest import need_model
from rtbench.core.scenes import families
from rtbench.core.errors import RtbenchError
from rtbench.core.scenes import load_scene, scene_kind


def digest(s):
    return hashlib.sha256(s.vertices.tobytes() + s.faces.tobytes()).hexdigest()


def test_grid_counts_types_and_copies():
    base = need_model("cow")
    s = load_scene("grid:cow:3x2")
    assert s.n_triangles == 6 * base.n_triangles and s.vertices.shape[0] == 6 * base.vertices.shape[0]
    assert s.vertices.dtype == np.float32 and s.faces.dtype == np.int32
    nv = base.vertices.shape[0]
    # each copy is the model's own mesh, renumbered: same faces offset by k * V
    f = s.faces.reshape(6, -1, 3)
    for k in range(6):
        assert np.array_equal(f[k], base.faces + k * nv)
    # each copy a rigid motion of the model (edge lengths kept, to float32 rounding)
    v = s.vertices.reshape(6, nv, 3).astype(np.float64)
    e0 = np.linalg.norm(v[0][base.faces[:, 0]] - v[0][base.faces[:, 1]], axis=1)
    for k in range(1, 6):
        ek = np.linalg.norm(v[k][base.faces[:, 0]] - v[k][base.faces[:, 1]], axis=1)
        assert np.allclose(ek, e0, rtol=1e-5, atol=1e-6)
    # standing on y = 0, copies apart (each within its own cell of the grid)
    assert abs(float(s.vertices[:, 1].min())) < 1e-6
    centres = v.mean(axis=1)
    d = np.linalg.norm(centres[:, None, [0, 2]] - centres[None, :, [0, 2]], axis=2)
    assert d[~np.eye(6, dtype=bool)].min() > 1.0
    # each copy turned by its own angle
    assert len({round(float(np.arctan2(*(v[k, 1] - v[k, 0])[[0, 2]])), 4) for k in range(6)}) == 6


def test_families_are_deterministic_and_seeded_by_spec():
    need_model("cow")
    assert digest(load_scene("grid:cow:2x2")) == digest(load_scene("grid:cow:2x2"))
    assert digest(load_scene("soup:5000")) == digest(load_scene("soup:5000"))
    assert digest(load_scene("soup:5000")) != digest(load_scene("soup:5001"))


def test_soup_thin_triangles_in_the_box():
    s = load_scene("soup:20000")
    assert s.n_triangles == 20000 and s.vertices.shape == (60000, 3)
    t = s.triangles.astype(np.float64)
    assert np.abs(t).max() < 1.2
    e = np.linalg.norm(t[:, 1] - t[:, 0], axis=1)
    area = 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)
    assert (area > 0).all()
    assert np.allclose(e, min(1.0, 6 / 20000 ** (1 / 3)), rtol=1e-4)
    assert np.median(area / e ** 2) < 0.02  # needles: a 1:50 aspect


def test_soup_chunking_fixes_the_bytes(monkeypatch):
    a = families.soup("soup:3000", 3000)
    monkeypatch.setattr(families, "SOUP_CHUNK", 1000)
    b = families.soup("soup:3000", 3000)
    assert a.n_triangles == b.n_triangles  # other chunks: other bytes (documented), same shape
    assert not np.array_equal(a.vertices, b.vertices)


@pytest.mark.parametrize("spec,why", [
    ("grid:cow:0x2", "at least 1x1"), ("grid:nosuch:2x2", "unknown model"), ("grid:cow", "not a family spec"),
    ("soup:0", "1 to"), ("soup:x", "not a family spec"), ("grid:cow:2x", "not a family spec"),
])
def test_bad_specs_are_one_line(spec, why):
    with pytest.raises(RtbenchError, match=why):
        scene_kind(spec)


def test_family_that_does_not_fit_says_so(monkeypatch):
    import rtbench.core.camera as camera

    monkeypatch.setattr(camera, "host_memory", lambda: 1 << 20)
    with pytest.raises(RtbenchError, match="does not fit.*GiB"):
        load_scene("soup:1000000")


def test_sizes_without_generating():
    base = need_model("cow")
    assert families.size("grid:cow:4x3", load_scene) == (12 * base.vertices.shape[0], 12 * base.n_triangles)
    assert families.size("soup:77", load_scene) == (231, 77)
    assert families.size("cow", load_scene) is None


@pytest.mark.slow
def test_bunny_grid_32x32_speed_and_memory():
    """71M triangles, 18-19 bytes a triangle; the 10 s target is measured in
    results/cpu-big-scenes/loading.json (6.5 s on the shared VM): here only a bound a loaded CI
    machine keeps."""
    need_model("stanford-bunny")
    t0 = time.perf_counter()
    s = load_scene("grid:stanford-bunny:32x32")
    dt = time.perf_counter() - t0
    assert s.n_triangles == 71_117_824
    assert (s.vertices.nbytes + s.faces.nbytes) / s.n_triangles < 19
    assert dt <= 30.0, dt
