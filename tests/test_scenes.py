"""Scenes: procedural plane and sphere, the pinned models, validation of arrays."""

import numpy as np
import pytest

from conftest import need_model
from rtbench.core.errors import RtbenchError
from rtbench.core.scenes import from_arrays, load_scene, plane, scene_kind, sphere


def edge_use(faces):
    """How many faces use each undirected edge, and each directed edge (for winding)."""
    f = faces.astype(np.int64)
    directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    und = np.sort(directed, axis=1)
    _, cnt = np.unique(und, axis=0, return_counts=True)
    _, dcnt = np.unique(directed, axis=0, return_counts=True)
    return cnt, dcnt


@pytest.mark.parametrize("n", [8, 32, 128, 512, 2048, 8192, 32768, 2 * 7 * 7])
def test_plane_counts_and_normals(n):
    s = plane(n)
    assert s.n_triangles == n
    assert s.vertices.dtype == np.float32 and s.faces.dtype == np.int32
    t = s.triangles.astype(np.float64)
    nrm = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    assert (nrm[:, 1] > 0).all(), "every plane triangle faces the light (+y)"
    assert np.allclose(np.abs(nrm[:, 1]).sum() / 2, 4.0)  # the 2x2 square is covered once
    lo, hi = s.bounds
    assert np.allclose(lo, [-1, 0, -1]) and np.allclose(hi, [1, 0, 1])


def test_plane_millions():
    s = load_scene("plane:2000000")
    assert s.n_triangles == 2_000_000


@pytest.mark.parametrize("spec", ["plane:0", "plane:7", "plane:10", "plane:-8", "plane:x"])
def test_plane_bad_counts(spec):
    with pytest.raises(RtbenchError, match=r"plane|unknown scene"):
        load_scene(spec)


def test_floor_once_only():
    """Two floors would lie in one plane (z-fighting): the spec is refused, by scene_kind too
    (an experiment file is checked with it before anything runs)."""
    assert load_scene("sphere+floor").n_triangles == 722
    for f in (load_scene, scene_kind):
        with pytest.raises(RtbenchError, match=r"'\+floor' given twice"):
            f("sphere+floor+floor")


def test_sphere_closed_720():
    s = sphere()
    assert s.n_triangles == 720
    cnt, dcnt = edge_use(s.faces)
    assert (cnt == 2).all(), "closed: every edge shared by exactly two triangles"
    assert (dcnt == 1).all(), "consistent winding"
    t = s.triangles.astype(np.float64)
    nrm = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    assert (np.einsum("ij,ij->i", nrm, t.mean(axis=1)) > 0).all(), "outward normals"


def test_cow_model():
    s = need_model("cow")
    assert s.n_triangles == 5804
    cnt, _ = edge_use(s.faces)
    assert (cnt == 2).all(), "the cow is closed (used by the watertightness tests)"


@pytest.mark.parametrize("name", ["spot", "teapot", "homer", "stanford-bunny"])
def test_models_load(name):
    s = need_model(name)
    assert s.n_triangles > 1000
    assert np.isfinite(s.vertices).all()
    assert s.faces.min() >= 0 and s.faces.max() < len(s.vertices)


def test_unknown_scene_lists_valid():
    with pytest.raises(RtbenchError) as e:
        load_scene("cube")
    msg = str(e.value)
    assert "cube" in msg and "plane:N" in msg and "sphere" in msg and "cow" in msg


def test_triangles_view():
    s = sphere()
    assert s.triangles.shape == (720, 3, 3) and s.triangles.dtype == np.float32
    assert np.array_equal(s.triangles[5], s.vertices[s.faces[5]])


def test_transformed_and_epsilon_scale():
    s = sphere()
    eps = s.ray_epsilon
    assert eps > 0
    for k in (1e-4, 1e-3, 1e4, 1e5):
        t = s.transformed(k)
        assert np.allclose(t.vertices, s.vertices * k, rtol=1e-6)
        assert t.ray_epsilon == pytest.approx(eps * k, rel=1e-3), "offset scales with the scene"
    far = s.transformed(1.0, (1e5, 0, 0))
    # far from the origin the offset must exceed the float32 spacing there
    assert far.ray_epsilon >= 2 * np.spacing(np.float32(1e5))


def test_from_arrays_validation():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    f = np.array([[0, 1, 2]])
    assert from_arrays("ok", v, f).n_triangles == 1
    bad = [
        (v, np.array([[0, 1, 3]]), "out of range"),
        (v, np.array([[0, -1, 2]]), "out of range"),
        (v, np.zeros((0, 3), int), "no triangles"),
        (v, np.array([[0, 1]]), "not triangles"),
        (v, np.array([[0.0, 1.0, 2.0]]), "not integers"),
        (np.array([[0, 0, 0], [1, 0, 0], [np.nan, 1, 0]]), f, "non-finite"),
        (np.array([[0, 0, 0], [1e39, 0, 0], [0, 1, 0]]), f, "float32 range"),
        (np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]]), f, "degenerate"),
        (v[:, :2], f, "3D points"),
    ]
    for vv, ff, why in bad:
        with pytest.raises(RtbenchError, match=why):
            from_arrays("arr", vv, ff, source="file.obj")


def test_error_names_source():
    with pytest.raises(RtbenchError, match=r"^my/file\.obj: "):
        from_arrays("file", np.zeros((3, 3)), np.array([[0, 1, 2]]), source="my/file.obj")


def test_ray_epsilon_from_the_bounds_equals_the_pass_over_the_vertices():
    # max |v| is taken from the bounds (no pass over a big scene's vertices): the same number
    from rtbench.core.scenes.scene import Scene

    rng = np.random.default_rng(3)
    for shift in (0.0, -50.0, 1e4):
        v = (rng.normal(size=(500, 3)) * 7 + shift).astype(np.float32)
        s = Scene("t", v, rng.integers(0, 500, size=(300, 3)).astype(np.int32))
        lo, hi = s.bounds
        diag = float(np.linalg.norm(hi.astype(np.float64) - lo))
        want = 1e-4 * diag + 2.0 * float(np.abs(v).max()) * float(np.finfo(np.float32).eps)
        assert s.ray_epsilon == want


def test_materialize_reads_a_cached_scene_in(tmp_path):
    from rtbench.core.scenes.scene import Scene

    np.save(tmp_path / "v.npy", np.arange(3 * 5000, dtype=np.float32).reshape(-1, 3))
    np.save(tmp_path / "f.npy", np.arange(3 * 4000, dtype=np.int32).reshape(-1, 3) % 5000)
    v = np.load(tmp_path / "v.npy", mmap_mode="c")
    f = np.load(tmp_path / "f.npy", mmap_mode="c")
    s = Scene("mm", v, f)
    assert s.materialize() is s and "bounds" in s._cache
    assert s.bounds[1][0] == 3 * 4999
    for a, m in ((s.vertices, v), (s.faces, f)):  # the process's own copy, the same bytes
        assert type(a) is np.ndarray and a.flags.owndata and a.flags.c_contiguous and (a == m).all()
