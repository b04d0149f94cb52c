"""Mesh files of any format trimesh reads, the fast OBJ, OFF, ASCII PLY and STL paths and the scene cache (issue 18)."""

import json
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from conftest import need_model
from rtbench.core.scenes import cache as scene_cache
from rtbench.core.scenes import formats
from rtbench.core.scenes.formats import obj, off, ply, scan, stl
from rtbench.core.errors import RtbenchError
from rtbench.core.scenes import load_scene
from rtbench.core.scenes.formats.obj import load_obj


@pytest.fixture
def cache(tmp_path, monkeypatch):
    d = tmp_path / "scene-cache"
    monkeypatch.setenv("RTBENCH_SCENE_CACHE", str(d))
    monkeypatch.setattr(scene_cache, "MIN_BYTES", 0)
    return d


@pytest.fixture
def nocache(monkeypatch):
    monkeypatch.setenv("RTBENCH_SCENE_CACHE", "off")


def numba_image(scene, w=96, h=72):
    from rtbench import tracers
    from rtbench.core.camera import frame

    b = tracers.get("numba")
    return b.render(b.prepare(scene), frame(scene, w, h), w, h).image


@pytest.mark.parametrize("ext", ["ply", "stl", "glb", "off", "obj"])
def test_formats_load_the_same_triangles(tmp_path, nocache, ext):
    s = load_scene("grid:cow:2x1")
    t = load_scene(str(formats.save(s, tmp_path / f"g.{ext}")))
    assert t.n_triangles == s.n_triangles and t.vertices.dtype == np.float32 and t.faces.dtype == np.int32
    if ext in ("ply", "stl", "glb"):  # binary float32: bit for bit
        assert np.array_equal(t.triangles, s.triangles)
    else:  # text: trimesh writes 8 decimals
        assert np.abs(t.triangles - s.triangles).max() < 1e-6


def test_a_file_renders_as_the_same_mesh_saved_as_obj(tmp_path, nocache):
    s = load_scene("grid:cow:2x1")
    ref = numba_image(load_scene(str(formats.save(s, tmp_path / "g.obj"))))
    for ext in ("ply", "stl", "glb"):
        img = numba_image(load_scene(str(formats.save(s, tmp_path / f"g.{ext}"))))
        same = (img == ref).all(axis=-1).mean()
        assert same >= 0.999, (ext, same)


def test_multi_mesh_glb_is_flattened_with_transforms(tmp_path, nocache):
    import trimesh

    a, b = trimesh.creation.box(), trimesh.creation.icosphere(subdivisions=1)
    sc = trimesh.Scene()
    ta = trimesh.transformations.translation_matrix([3.0, 0.0, 0.0])
    tb = trimesh.transformations.rotation_matrix(0.5, [0, 1, 0])
    sc.add_geometry(a, transform=ta)
    sc.add_geometry(b, transform=tb)
    sc.export(str(tmp_path / "m.glb"))
    s = load_scene(str(tmp_path / "m.glb"))
    assert s.n_triangles == len(a.faces) + len(b.faces)
    want = np.concatenate([a.copy().apply_transform(ta).triangles, b.copy().apply_transform(tb).triangles])
    got = s.triangles.astype(np.float64)
    key = lambda t: np.lexsort(np.round(t.reshape(len(t), -1), 4).T)  # noqa: E731  order of parts is the file's
    assert np.allclose(got[key(got)], want[key(want)], atol=1e-5)


def test_bad_files_are_one_line(tmp_path, nocache):
    cases = {
        "empty.ply": b"",
        "junk.stl": b"\x00\x01garbage" * 3,
        "junk.glb": b"glTF\x02\x00\x00\x00\xff\xff",
        "trunc.ply": b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n"
                     b"property float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\n"
                     b"end_header\n\x00\x00",
        "nan.off": b"OFF\n3 1 0\n0 0 0\nnan 1 0\n0 1 1\n3 0 1 2\n",
        "flat.off": b"OFF\n3 1 0\n0 0 0\n1 1 1\n2 2 2\n3 0 1 2\n",
        "range.off": b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n",
        "points.ply": b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
                      b"property float z\nend_header\n0 0 0\n1 1 1\n",
    }
    for name, data in cases.items():
        (tmp_path / name).write_bytes(data)
        with pytest.raises(RtbenchError) as e:
            load_scene(str(tmp_path / name))
        msg = str(e.value)
        assert "\n" not in msg and str(tmp_path / name) in msg, (name, msg)
    assert "non-finite" in _err(tmp_path / "nan.off")
    assert "degenerate" in _err(tmp_path / "flat.off")
    with pytest.raises(RtbenchError, match="unsupported mesh format"):
        formats.load_mesh(tmp_path / "nan.off.xyz") if (tmp_path / "nan.off.xyz").write_bytes(b"1") else None
    with pytest.raises(RtbenchError, match="no such file"):
        load_scene(str(tmp_path / "none.ply"))
    with pytest.raises(RtbenchError, match="folder"):
        formats.load_mesh(tmp_path)


def _err(p):
    with pytest.raises(RtbenchError) as e:
        load_scene(str(p))
    return str(e.value)


# ---------------------------------------------------------------- the fast OBJ path

def test_fast_obj_equals_the_general_reader_on_the_models():
    for m in ("cow", "stanford-bunny", "homer", "teapot"):
        s = need_model(m)
        got = obj.read_file(s.source)
        assert got is not None, m
        assert np.array_equal(got[0].astype(np.float32), s.vertices) and np.array_equal(got[1], s.faces), m


def test_fast_obj_relative_indices_count_back_from_the_line(tmp_path):
    p = tmp_path / "rel.obj"
    p.write_bytes(b"v -2 0 0\nv -1 0 0\nv -1.5 1 0\nf -3 -2 -1\nv 1 0 0\nv 2 0 0\nv 1.5 1 0\nf -3 -2 -1\n")
    v, f = obj.read_file(p)
    assert f.tolist() == [[0, 1, 2], [3, 4, 5]]
    assert v[3].tolist() == [1, 0, 0]


@pytest.mark.parametrize("text", [
    b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3 \n\tf 1 2 3\n",  # a tab
    b"v 0 0 0\r\nv 1 0 0\r\nv 0 1 0\r\nf 1 2 3\r\n",  # CR
    b"v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 1\nf 1//1 2//1 3//1\n",  # normals, slashes
    b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 4 3\n",  # a quad
    b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n",  # out of range
    b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 0\n",  # index 0
    b"v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n",  # not a plain number
    b"v 0 0 0 1\nv 1 0 0 1\nv 0 1 0 1\nf 1 2 3\n",  # w
    b"v 0 0 0\nv 1 0 0\nv 0 1 0\n f 1 2 3\n",  # indented
    b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3 # comment\n",
    b"v 0 0 0\nv 1.2.3 0 0\nv 0 1 0\nf 1 2 3\n",
    b"g part\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",
])
def test_fast_obj_leaves_anything_else_to_the_general_reader(tmp_path, text):
    assert_not_plain(obj, tmp_path / "x.obj", text)


def assert_not_plain(reader, p, text):
    p.write_bytes(text)
    assert reader.read_file(p) is None


def test_big_obj_goes_the_fast_path_and_matches(tmp_path, nocache, monkeypatch):
    s = load_scene("grid:cow:2x2")
    p = formats.save(s, tmp_path / "g.obj")
    monkeypatch.setattr(formats, "FAST_TEXT_BYTES", 0)
    calls = []
    real = obj.read_file
    monkeypatch.setattr(obj, "read_file", lambda q: calls.append(q) or real(q))
    fast = formats.load_mesh(p)
    assert calls
    slow = load_obj(p)
    assert np.array_equal(fast.vertices, slow.vertices) and np.array_equal(fast.faces, slow.faces)


# ---------------------------------------------------------------- the fast OFF path

def trimesh_read(p, fmt="off"):
    """(vertices, faces) as trimesh's own reader makes them, or None where it refuses the file."""
    import trimesh

    try:
        m = trimesh.load(str(p), file_type=fmt, process=False)
    except Exception:  # noqa: BLE001  (its readers raise many types)
        return None
    return np.asarray(m.vertices), np.asarray(m.faces)


def test_fast_off_equals_trimesh_on_a_saved_grid(tmp_path):
    p = formats.save(load_scene("grid:cow:2x1"), tmp_path / "g.off")
    got, ref = off.read_file(p), trimesh_read(p)
    assert got is not None
    assert np.array_equal(got[0].view(np.uint32), ref[0].astype(np.float32).view(np.uint32))
    assert np.array_equal(got[1], ref[1])
    assert got[0].dtype == np.float32 and got[1].dtype == np.int32


def test_fast_off_reads_spaces_counts_and_decimals_as_trimesh_does(tmp_path):
    p = tmp_path / "x.off"
    p.write_bytes(b"OFF\n 3  1 \n  -1.5e+2 .25 7\n1. 0 -0\n+2 1E-3 0.1\n 3  0 2   1 \n\n")
    got, ref = off.read_file(p), trimesh_read(p)
    assert got is not None and ref is not None
    assert np.array_equal(got[0].view(np.uint32), ref[0].astype(np.float32).view(np.uint32))
    assert got[1].tolist() == ref[1].tolist() == [[0, 2, 1]]


@pytest.mark.parametrize("text", [
    b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2",  # no final newline: still plain
])
def test_fast_off_takes_a_file_without_its_last_newline(tmp_path, text):
    p = tmp_path / "x.off"
    p.write_bytes(text)
    assert off.read_file(p)[1].tolist() == [[0, 1, 2]]


@pytest.mark.parametrize("text", [
    b"OFF\r\n3 1 0\r\n0 0 0\r\n1 0 0\r\n0 1 0\r\n3 0 1 2\r\n",  # CR
    b"OFF\n3 1 0\n0\t0 0\n1 0 0\n0 1 0\n3 0 1 2\n",  # a tab
    b"OFF\n# made by hand\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n",  # a comment
    b"COFF\n3 1 0\n0 0 0 1 1 1 1\n1 0 0 1 1 1 1\n0 1 0 1 1 1 1\n3 0 1 2\n",  # colours
    b"OFF 3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n",  # counts on the header line
    b"OFF\n4 1 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n",  # a quad
    b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2 255 0 0\n",  # a face colour
    b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 3\n",  # out of range
    b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 -1\n",  # negative
    b"OFF\n3 1 0\n0 0 0\nnan 0 0\n0 1 0\n3 0 1 2\n",  # not a plain number
    b"OFF\n3 1 0\n0 0 0\n1.2.3 0 0\n0 1 0\n3 0 1 2\n",
    b"OFF\n3 1 0\n0 0 0\n1-2 0 0\n0 1 0\n3 0 1 2\n",
    b"OFF\n3 1 0\n0 0 0\n1e 0 0\n0 1 0\n3 0 1 2\n",
    b"OFF\n3 1 0\n0 0 0\n1 0\n0 1 0\n3 0 1 2\n",  # two numbers
    b"OFF\n3 1 0\n0 0 0\n\n1 0 0\n0 1 0\n3 0 1 2\n",  # a blank line between
    b"OFF\n3 2 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n",  # a face short
    b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n3 0 2 1\n",  # a face more
    b"OFF\n0 0 0\n",
    b"OFF\n3 2000000000 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n",  # a count the file cannot hold: nothing sized by it
    b"OFF\n3 x 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n",
])
def test_fast_off_leaves_anything_else_to_trimesh(tmp_path, text):
    assert_not_plain(off, tmp_path / "x.off", text)


PLY_HEAD = ("ply\nformat ascii 1.0\ncomment drawn\nelement vertex {nv}\nproperty {t} x\nproperty {t} y\n"
            "property {t} z\nelement face {nf}\nproperty list uchar int vertex_indices\nend_header\n")


PLY_OK = PLY_HEAD.format(nv=3, nf=1, t="float") + "0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n"


def test_fast_ply_reads_a_plain_file(tmp_path):
    p = tmp_path / "x.ply"
    p.write_text(PLY_OK, encoding="ascii")
    assert ply.read_file(p)[1].tolist() == [[0, 1, 2]]


@pytest.mark.parametrize("change", [
    ("format ascii 1.0", "format binary_little_endian 1.0"),
    ("property float z\n", "property float z\nproperty float nx\n"),  # normals
    ("vertex_indices\n", "vertex_indices\nproperty uchar red\n"),  # a face colour
    ("element face 1\n", "element edge 0\nelement face 1\n"),  # another element
    ("property float y\nproperty float z", "property float z\nproperty float y"),  # order
    ("uchar int", "uchar float"),
    ("3 0 1 2", "4 0 1 2 0"),  # a polygon
    ("\n", "\r\n"),  # CRLF
    ("end_header\n", "end_header \n"),
    ("element vertex 3", "element vertex 4"),
])
def test_fast_ply_leaves_anything_else_to_trimesh(tmp_path, change):
    assert_not_plain(ply, tmp_path / "x.ply", PLY_OK.replace(*change).encode())


OFF_NUMBER = st.sampled_from(["0", "1", "-1", "1.5", ".5", "1.", "1e3", "-2E-2", "+4", "007", "0.1", "-0",
                              "123456.789e-12", "3.4028235e38", "5e-324"])
OFF_BAD = st.sampled_from(["1e", "e1", "1-2", "nan", "inf", ".", "x", "1_0", "1.0", "-1", "+1", "99", "1,5", "0x1"])
OFF_GAP = st.sampled_from([" ", "  ", " \t", "\r", ""])


def counted_head(fmt, nv, nf, draw):
    if fmt == "off":
        return f"OFF\n{nv} {nf} 0\n"
    return PLY_HEAD.format(nv=nv, nf=nf, t=draw(st.sampled_from(["float", "double"])))


@st.composite
def counted_file(draw, fmt):
    """Well-formed OFF or ASCII PLY text with at most a few faults drawn in: counts off by one, a
    bad token (a vertex's or a face's), an odd gap, an extra column, a blank line, something after
    the faces."""
    nv, nf = draw(st.integers(3, 5)), draw(st.integers(1, 4))
    rows = [draw(st.lists(OFF_NUMBER, min_size=3, max_size=3)) for _ in range(nv)]
    rows += [["3"] + [str(draw(st.integers(0, nv - 1))) for _ in range(3)] for _ in range(nf)]
    hv, hf = nv, nf
    if draw(st.booleans()):
        fault = draw(st.sampled_from(["count", "token", "gap", "column", "blank", "indent"]))
        i = draw(st.integers(0, len(rows) - 1))
        j = draw(st.integers(0, len(rows[i]) - 1))
        if fault == "count":
            hv, hf = (hv + draw(st.sampled_from([1, -1])), hf) if draw(st.booleans()) else (hv, hf + 1)
        elif fault == "token":
            rows[i][j] = draw(OFF_BAD)
        elif fault == "gap":
            rows[i][j] = rows[i][j] + draw(OFF_GAP)
        elif fault == "column":
            rows[i].append(draw(st.sampled_from(["1", "0.5", "255"])))
        elif fault == "blank":
            rows.insert(i, [])
        else:
            rows[i][0] = "  " + rows[i][0]
    tail = draw(st.sampled_from(["", "\n", "\n\n", " \n", "\n3 0 1 2\n"]))
    return (counted_head(fmt, hv, hf, draw) + "\n".join(" ".join(r) for r in rows) + tail).encode()


FAST = {"off": off, "ply": ply, "stl": stl}


@pytest.mark.parametrize("fmt", ["off", "ply"])
def test_fast_off_and_ply_whenever_they_read_a_file_trimesh_reads_the_same(tmp_path_factory, fmt):
    """The readers' promise: None, or exactly what trimesh makes of the file (vertices as rtbench
    keeps them, float32: trimesh rounds a PLY's float properties on reading)."""
    accepted = []

    @given(counted_file(fmt))
    @settings(max_examples=400, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
    def run(data):
        p = tmp_path_factory.mktemp(fmt) / f"x.{fmt}"
        p.write_bytes(data)
        got = FAST[fmt].read_file(p)
        if got is None:
            return
        accepted.append(1)
        ref = trimesh_read(p, fmt)
        assert ref is not None, data
        assert np.array_equal(got[0].view(np.uint32), ref[0].astype(np.float32).view(np.uint32)), data
        assert got[1].tolist() == ref[1].tolist(), data

    run()
    assert len(accepted) > 100  # the drawn files are mostly plain: the promise is tested, not skipped


@pytest.mark.parametrize("fmt", ["off", "ply", "stl"])
def test_big_text_files_go_the_fast_path_and_load_as_trimesh_does(tmp_path, nocache, monkeypatch, fmt):
    import trimesh

    s = load_scene("grid:cow:2x2")
    p = tmp_path / f"g.{fmt}"
    m = trimesh.Trimesh(s.vertices.astype(np.float64), s.faces, process=False)
    data = {"off": lambda: m.export(file_type="off"), "ply": lambda: m.export(file_type="ply", encoding="ascii"),
            "stl": lambda: m.export(file_type="stl_ascii")}[fmt]()
    p.write_bytes(data.encode() if isinstance(data, str) else data)
    calls = []
    reader = FAST[fmt]
    real = reader.read_file
    monkeypatch.setattr(reader, "read_file", lambda q: calls.append(q) or real(q))
    monkeypatch.setattr(formats, "FAST_TEXT_BYTES", 0)
    fast = formats.load_mesh(p)
    assert calls
    monkeypatch.setattr(formats, "FAST_TEXT_BYTES", 1 << 62)
    slow = formats.load_mesh(p)
    assert np.array_equal(fast.vertices, slow.vertices) and np.array_equal(fast.faces, slow.faces)


BIN_NP = {"float": "<f4", "float32": "<f4", "double": "<f8", "uchar": "u1", "char": "i1", "uint8": "u1",
          "int": "<i4", "int32": "<i4", "uint": "<u4", "uint32": "<u4"}


@st.composite
def binary_ply(draw):
    """A binary little-endian PLY of the plain layout (x y z float or double, ``list <count>
    <index> vertex_indices``) with at most one fault drawn in: a polygon, an index out of range, a
    non-finite or huge number, the file cut or lengthened, a count off by one."""
    nv, nf = draw(st.integers(3, 6)), draw(st.integers(1, 5))
    vt = [draw(st.sampled_from(["float", "float32", "double"])) for _ in "xyz"]
    ct, it = draw(st.sampled_from(["uchar", "uint8", "char"])), draw(st.sampled_from(["int", "int32", "uint", "uint32"]))
    num = st.sampled_from([0.0, 1.0, -1.0, 0.1, 1 / 3, 1e-7, 3.5e5, -2.25, 1e-40, 0.30000001192092896])
    verts = [[draw(num) for _ in range(3)] for _ in range(nv)]
    faces = [[draw(st.integers(0, nv - 1)) for _ in range(3)] for _ in range(nf)]
    counts = [3] * nf
    fault = draw(st.sampled_from([None, None, "polygon", "index", "number", "cut", "long", "head"]))
    i, j = draw(st.integers(0, nv - 1)), draw(st.integers(0, nf - 1))
    hv, hf = nv, nf
    if fault == "polygon":
        counts[j] = draw(st.sampled_from([2, 4]))
        faces[j] = faces[j][:counts[j]] + [0] * (counts[j] - 3)
    elif fault == "index":
        faces[j][draw(st.integers(0, 2))] = draw(st.sampled_from([nv, nv + 7] + ([2**31, 2**32 - 1] if "u" in it else [-1])))
    elif fault == "number":
        verts[i][draw(st.integers(0, 2))] = draw(st.sampled_from([float("nan"), float("inf"), 1e35, 1e39]))
    elif fault == "head":
        hv, hf = (hv + draw(st.sampled_from([1, -1])), hf) if draw(st.booleans()) else (hv, hf + 1)
    head = ("ply\nformat binary_little_endian 1.0\n" + draw(st.sampled_from(["", "comment drawn\n"]))
            + f"element vertex {hv}\n" + "".join(f"property {t} {c}\n" for t, c in zip(vt, "xyz"))
            + f"element face {hf}\nproperty list {ct} {it} {draw(st.sampled_from(['vertex_indices', 'vertex_index']))}\n"
            + "end_header\n").encode()
    with np.errstate(over="ignore"):  # 1e39 as a float: inf
        body = b"".join(np.array(v[k], BIN_NP[vt[k]]).tobytes() for v in verts for k in range(3))
    body += b"".join(np.array(c, BIN_NP[ct]).tobytes() + np.array(f, BIN_NP[it]).tobytes()
                     for c, f in zip(counts, faces))
    if fault == "cut":
        body = body[:-draw(st.integers(1, 5))]
    elif fault == "long":
        body += b"\0" * draw(st.integers(1, 5))
    return head + body


def test_binary_ply_whenever_it_reads_a_file_trimesh_reads_the_same(tmp_path_factory, monkeypatch):
    """read_binary's promise: None, a one-line refusal of a file trimesh refuses too (its size is
    not its header's), or exactly what trimesh makes of it; and through load_scene, the same
    Scene or the same one-line error as the general path (trimesh's reader, then validation)."""
    monkeypatch.setenv("RTBENCH_SCENE_CACHE", "off")
    accepted = []

    def load(p):
        try:
            s = formats.load_mesh(p)
            return s.vertices.view(np.uint32).tolist(), s.faces.tolist()
        except RtbenchError as e:
            return str(e)

    @given(binary_ply())
    @settings(max_examples=300, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
    def run(data):
        p = tmp_path_factory.mktemp("bply") / "x.ply"
        p.write_bytes(data)
        ref = trimesh_read(p, "ply")
        try:
            got = ply.read_binary(p, str(p))
        except RtbenchError as e:
            # trimesh refuses it too, or (cut before the faces) finds no faces
            assert (ref is None or not len(ref[1])) and "\n" not in str(e) and "binary PLY" in str(e), (data, str(e))
            return
        if got is None:
            return
        accepted.append(1)
        assert ref is not None, data
        assert got[0].dtype == np.float32 and got[1].dtype == np.int32 and got[0].flags.c_contiguous
        assert np.array_equal(got[0].view(np.uint32), ref[0].astype(np.float32).view(np.uint32)), data
        assert got[1].tolist() == ref[1].tolist(), data
        fast = load(p)
        with monkeypatch.context() as m:
            m.setattr(ply, "read_binary", lambda path, label: None)
            assert load(p) == fast, data

    run()
    assert len(accepted) > 60  # a quarter of the drawn files are plain: the promise is tested, not skipped


def test_binary_ply_takes_the_numpy_path_at_any_size(tmp_path, nocache, monkeypatch):
    """A saved scene (trimesh writes the plain layout) and write_binary's file load without
    trimesh, bit for bit; a cut or lengthened one is one line naming both sizes."""
    from rtbench.core.scenes.formats import general

    s = load_scene("grid:cow:2x1")
    monkeypatch.setattr(general, "load", lambda *a: pytest.fail("trimesh's reader used"))
    for p in (formats.save(s, tmp_path / "g.ply"), ply.write_binary(tmp_path / "w.ply", s.vertices, s.faces)):
        t = load_scene(str(p))
        assert np.array_equal(t.vertices, s.vertices) and np.array_equal(t.faces, s.faces)
    data = (tmp_path / "w.ply").read_bytes()
    for name, cut, says in [("cut.ply", data[:-1], "truncated binary PLY"), ("long.ply", data + b"\0", "binary PLY of the wrong size")]:
        (tmp_path / name).write_bytes(cut)
        msg = _err(tmp_path / name)
        assert msg.startswith(f"{tmp_path / name}: {says}: its header promises {len(s.vertices)} vertices and "
                              f"{s.n_triangles} faces ({len(data)} bytes), the file has {len(cut)} bytes"), msg


def test_truncated_ascii_ply_and_binary_stl_are_one_line(tmp_path, nocache):
    """trimesh's ASCII PLY reader drops the rows a cut file lacks; a cut binary STL it tries as text."""
    import trimesh

    s = load_scene("grid:cow:1x1")
    m = trimesh.Trimesh(s.vertices.astype(np.float64), s.faces, process=False)
    for name, data, says in [("a.ply", m.export(file_type="ply", encoding="ascii"), "truncated PLY file: its header "
                              f"promises {s.n_triangles} face rows"),
                             ("b.stl", m.export(file_type="stl"), f"truncated binary STL: its header promises "
                              f"{s.n_triangles} facets")]:
        p = tmp_path / name
        p.write_bytes(data[:len(data) - 100])
        msg = _err(p)
        assert msg.startswith(f"{p}: {says}"), msg


def test_a_broken_gltf_is_one_line_not_the_folders_model_gltf(tmp_path, nocache):
    """trimesh reads the folder's model.gltf in place of a .gltf that is not JSON."""
    import trimesh

    for name, data in trimesh.creation.icosphere(subdivisions=1).export(file_type="gltf").items():
        (tmp_path / name).write_bytes(data)
    assert load_scene(str(tmp_path / "model.gltf")).n_triangles == 80
    for text, says in [("{broken", "not JSON"), ("[1, 2]", "not an object"), ("\ufeff{broken", "not JSON")]:
        p = tmp_path / "broken.gltf"
        p.write_text(text, encoding="utf-8")
        msg = _err(p)
        assert msg.startswith(f"{p}: could not be read as GLTF") and says in msg, msg


@pytest.mark.parametrize("cut, says", [
    (lambda d: d[:len(d) * 2 // 3], "faces, "),  # the last third of the faces gone
    (lambda d: d.rstrip()[:d.rstrip().rfind(b" ")], "of its 3 indices"),  # the last index gone
])
def test_truncated_off_is_one_line_not_part_of_the_mesh(tmp_path, nocache, cut, says):
    """The header's counts say a truncated OFF is short; trimesh's reader would take what is there."""
    d = formats.save(load_scene("grid:cow:1x1"), tmp_path / "g.off").read_bytes()
    p = tmp_path / "cut.off"
    p.write_bytes(cut(d))
    msg = _err(p)
    assert msg.startswith(f"{p}: truncated OFF file") and says in msg, msg


# ---------------------------------------------------------------- the fast ASCII STL path

def stl_text(facets, name="part", indent="  ", end="endsolid part\n"):
    """ASCII STL of facets ((normal, (v0, v1, v2)) with number strings), as CAD exporters write it."""
    out = [f"solid {name}".rstrip() + "\n"]
    for nrm, vs in facets:
        out.append(f"{indent}facet normal {' '.join(nrm)}\n{indent * 2}outer loop\n")
        out += [f"{indent * 3}vertex {' '.join(v)}\n" for v in vs]
        out.append(f"{indent * 2}endloop\n{indent}endfacet\n")
    return "".join(out) + end


TRI = (("0", "0", "1"), (("0", "0", "0"), ("1", "0", "0"), ("0", "1", "0")))


@pytest.mark.parametrize("name, text", [
    ("x.off", b"OFF\n3 1 0\n0 0 0\n1e39 0 0\n0 1 0\n3 0 1 2\n"),
    ("y.off", b"OFF\n3 1 0\n0 0 0\n9999999999999999999e22 0 0\n0 1 0\n3 0 1 2\n"),  # the quick path's own inf
    ("x.ply", (PLY_HEAD.format(nv=3, nf=1, t="double") + "0 0 0\n1e39 0 0\n0 1 0\n3 0 1 2\n").encode()),
    ("x.stl", stl_text([(TRI[0], (TRI[1][0], ("1e39", "0", "0"), TRI[1][2]))]).encode()),
])
def test_a_number_past_float32_is_the_same_error_on_both_paths(tmp_path, nocache, monkeypatch, name, text):
    """The fast readers leave such a file to the general path, which words it (as float64)."""
    p = tmp_path / name
    p.write_bytes(text)
    assert FAST[name[-3:]].read_file(p) is None
    msgs = []
    for threshold in (0, 1 << 62):
        monkeypatch.setattr(formats, "FAST_TEXT_BYTES", threshold)
        msgs.append(_err(p))
    assert msgs[0] == msgs[1] == f"{p}: vertex 2 is beyond float32 range (|x| > 1e30)"


def test_fast_stl_equals_trimesh_on_a_saved_grid_across_chunks(tmp_path, monkeypatch):
    import trimesh

    s = load_scene("grid:cow:2x1")
    p = tmp_path / "g.stl"
    p.write_text(trimesh.Trimesh(s.vertices.astype(np.float64), s.faces, process=False).export(file_type="stl_ascii"),
                 encoding="ascii")
    monkeypatch.setattr(stl, "CHUNK", 4099)  # many chunks, each cut inside a line
    got, ref = stl.read_file(p), trimesh_read(p, "stl")
    assert got is not None and got[0].dtype == np.float32
    assert np.array_equal(got[0], ref[0].astype(np.float32)) and np.array_equal(got[1], ref[1])


@pytest.mark.parametrize("text", [
    stl_text([TRI]),
    stl_text([TRI, TRI], name="", indent="", end="endsolid"),  # no name, no indent, no last newline
    stl_text([TRI], end="endsolid part\n\n  \n"),
])
def test_fast_stl_reads_plain_files(tmp_path, text):
    p = tmp_path / "x.stl"
    p.write_text(text, encoding="ascii")
    got, ref = stl.read_file(p), trimesh_read(p, "stl")
    assert got is not None and np.array_equal(got[0], ref[0].astype(np.float32)) and np.array_equal(got[1], ref[1])


@pytest.mark.parametrize("text", [
    stl_text([TRI]).upper(),  # upper case
    stl_text([TRI]).replace("\n", "\r\n"),
    stl_text([TRI], indent="\t"),
    stl_text([TRI], name="vertex"),  # trimesh splits on the keyword, names too
    stl_text([TRI], name="a b"),
    stl_text([TRI]) + stl_text([TRI]),  # two solids
    stl_text([TRI], end=""),  # truncated
    stl_text([TRI]).replace("endloop\n", ""),
    stl_text([TRI]).replace("vertex 1 0 0", "vertex 1 0"),
    stl_text([TRI]).replace("vertex 1 0 0", "vertex 1 0 0 0"),
    stl_text([TRI]).replace("vertex 1 0 0", "vertex nan 0 0"),
    stl_text([TRI]).replace("facet normal 0 0 1", "facet normal"),
    stl_text([]),  # no facet
    " " + stl_text([TRI]),
])
def test_fast_stl_leaves_anything_else_to_trimesh(tmp_path, text):
    assert_not_plain(stl, tmp_path / "x.stl", text.encode())


@st.composite
def stl_file(draw):
    """A plain ASCII STL with at most one fault drawn in (a bad number, a missing or doubled line,
    an odd gap, a keyword's case, a cut)."""
    num = st.lists(OFF_NUMBER, min_size=3, max_size=3)
    facets = [(draw(num), [draw(num) for _ in range(3)]) for _ in range(draw(st.integers(1, 3)))]
    text = stl_text(facets, name=draw(st.sampled_from(["part", "", "Body_1.2"])),
                    indent=draw(st.sampled_from(["", " ", "  "])))
    lines = text.split("\n")
    fault = draw(st.sampled_from(["none", "none", "token", "drop", "double", "gap", "case", "cut"]))
    i = draw(st.integers(0, len(lines) - 1))
    if fault == "token":
        lines[i] = lines[i].rstrip() + " " + draw(OFF_BAD)
    elif fault == "drop":
        del lines[i]
    elif fault == "double":
        lines.insert(i, lines[i])
    elif fault == "gap":
        lines[i] = lines[i].replace(" ", draw(OFF_GAP), 1)
    elif fault == "case":
        lines[i] = lines[i].title()
    text = "\n".join(lines)
    if fault == "cut":
        text = text[:draw(st.integers(0, len(text)))]
    return text.encode()


def test_fast_stl_whenever_it_reads_a_file_trimesh_reads_the_same(tmp_path_factory, monkeypatch):
    monkeypatch.setattr(stl, "CHUNK", 37)  # chunks cut everywhere
    accepted = []

    @given(stl_file())
    @settings(max_examples=400, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
    def run(data):
        p = tmp_path_factory.mktemp("stl") / "x.stl"
        p.write_bytes(data)
        got = stl.read_file(p)
        if got is None:
            return
        accepted.append(1)
        ref = trimesh_read(p, "stl")
        assert ref is not None, data
        assert np.array_equal(got[0], ref[0].astype(np.float32)) and np.array_equal(got[1], ref[1]), data

    run()
    assert len(accepted) > 100


def float_tokens(seed=0, n=3000):
    """Decimal tokens that test a float parser: repr of float64s of every magnitude, float32s at
    9, 17 and 25 digits, float32 rounding midpoints written exactly and a hair either side of them,
    and the odd forms (signs, leading zeros, 19+ digits, exponents at the fast path's edge)."""
    rng = np.random.default_rng(seed)
    toks = [repr(float(x)) for x in rng.standard_normal(n) * 10.0 ** rng.integers(-30, 30, n)]
    f32 = (rng.standard_normal(n) * 10.0 ** rng.integers(-6, 6, n)).astype(np.float32)
    toks += [f"{float(x):.{d}g}" for x in f32 for d in (9, 17, 25)]
    nxt = np.nextafter(f32, np.float32(np.inf))
    mid = (f32.astype(np.float64) + nxt.astype(np.float64)) / 2  # exact in float64
    toks += [f"{m:.40g}" for m in mid] + [f"{m * (1 + 1e-16):.25g}" for m in mid] + [f"{m * (1 - 1e-16):.25g}" for m in mid]
    toks += ["0", "-0", "+0", "0.0", "-0.000", "000123.4500", ".5e-3", "5.", "1e22", "1e23", "1e-22", "1e-23",
             "9007199254740993", "9007199254740992.5", "12345678901234567890123", "0.12345678901234567890123",
             "3.4028235e38", "3.4028236e38", "1e39", "-1e39", "1.17549435e-38", "1e-45", "1e-46", "+7", "1E+2"]
    return [t.replace("inf", "1e999") for t in toks if "nan" not in t]


def test_float32_is_trimeshs_float32_of_strtod_bit_for_bit():
    """The quick conversion, where it answers, gives float32(Python's float(token)), the value
    trimesh's parser and rtbench's rounding to float32 make; elsewhere it hands the token on."""
    def quick(toks):
        n = 0
        for tok in toks:
            b = np.frombuffer(tok.encode(), np.uint8)
            assert scan.float_token(b, 0, len(b)) == len(b), tok
            v, ok = scan.parse_float32(b, 0, len(b))
            if ok:
                n += 1
                with np.errstate(over="ignore"):
                    want = np.float32(float(tok))
                assert np.float32(v).view(np.uint32) == want.view(np.uint32), tok
        return n

    assert quick(float_tokens()) > 0
    # what exporters write (9 or 17 digits of values of everyday size) takes the quick path
    rng = np.random.default_rng(2)
    everyday = [f"{float(x):.{d}g}" for x in rng.uniform(-1e3, 1e3, 2000).astype(np.float32) for d in (9, 17)]
    assert quick(everyday) >= 0.999 * len(everyday)


@given(st.floats(allow_nan=False, allow_infinity=False), st.integers(1, 30))
@settings(max_examples=2000, deadline=None, derandomize=True)
def test_float32_agrees_on_drawn_floats(x, digits):
    tok = f"{x:.{digits}g}".replace("inf", "1e999")
    b = np.frombuffer(tok.encode(), np.uint8)
    if scan.float_token(b, 0, len(b)) != len(b):  # not a plain decimal (never handed to it)
        return
    v, ok = scan.parse_float32(b, 0, len(b))
    if ok:
        with np.errstate(over="ignore"):
            assert np.float32(v).view(np.uint32) == np.float32(float(tok)).view(np.uint32), tok


@pytest.mark.parametrize("fmt", ["off", "ply"])
def test_fast_off_and_ply_read_midpoints_and_odd_numbers_as_trimesh_does(tmp_path, fmt):
    toks = [t for t in float_tokens(seed=3, n=300) if abs(float(t)) < 1e30]
    nv = len(toks) // 3
    body = "\n".join(" ".join(toks[3 * i:3 * i + 3]) for i in range(nv)) + "\n3 0 1 2\n"
    head = f"OFF\n{nv} 1 0\n" if fmt == "off" else PLY_HEAD.format(nv=nv, nf=1, t="double")
    p = tmp_path / f"odd.{fmt}"
    p.write_text(head + body, encoding="ascii")
    got, ref = FAST[fmt].read_file(p), trimesh_read(p, fmt)
    assert got is not None
    assert np.array_equal(got[0].view(np.uint32), ref[0].astype(np.float32).view(np.uint32))


def test_fast_stl_reads_midpoints_and_odd_numbers_as_trimesh_does(tmp_path, monkeypatch):
    toks = [t for t in float_tokens(seed=1, n=300) if abs(float(t)) < 1e30]
    tris = [(("0", "0", "1"), tuple(tuple(toks[(9 * k + 3 * c + i) % len(toks)] for i in range(3)) for c in range(3)))
            for k in range(len(toks) // 9 + 1)]
    p = tmp_path / "odd.stl"
    p.write_text(stl_text(tris), encoding="ascii")
    monkeypatch.setattr(stl, "CHUNK", 1000)
    got, ref = stl.read_file(p), trimesh_read(p, "stl")
    assert got is not None
    assert np.array_equal(got[0].view(np.uint32), ref[0].astype(np.float32).view(np.uint32))
    monkeypatch.setattr(stl, "FALLBACK_MAX", 2)  # more left for Python than a chunk may note: trimesh's
    assert stl.read_file(p) is None

# ---------------------------------------------------------------- the cache

def test_cache_second_load_is_a_map_of_the_same_arrays(tmp_path, cache):
    s = load_scene("grid:cow:2x2")
    p = formats.save(s, tmp_path / "g.ply")
    a = load_scene(str(p))
    e = scene_cache.entry_path(scene_cache.digest_of(p))
    assert {f.name for f in e.iterdir()} == {"vertices.npy", "faces.npy", "meta.json"}
    b = load_scene(str(p))
    assert isinstance(b.vertices.base, np.memmap)  # a view of the map, not a parse
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
    assert b.vertices.flags.writeable  # copy-on-write: writing never reaches the cache file
    b.vertices[0] = 99
    c = load_scene(str(p))
    assert np.array_equal(c.vertices, a.vertices)


def test_cache_key_follows_content_and_version(tmp_path, cache, monkeypatch):
    s = load_scene("grid:cow:1x1")
    p = formats.save(s, tmp_path / "g.ply")
    load_scene(str(p))
    monkeypatch.setattr(scene_cache, "version", lambda: "9.9.9")
    load_scene(str(p))
    p.write_bytes(formats.save(load_scene("grid:cow:2x1"), tmp_path / "h.ply").read_bytes())
    t = load_scene(str(p))
    assert t.n_triangles == 2 * s.n_triangles  # a changed file is never served the old entry
    f = f"-f{scene_cache.FORMAT}"
    names = sorted(e.name for e in cache.iterdir() if e.name.endswith(f))
    assert sum(n.endswith("-9.9.9" + f) for n in names) >= 2 and sum(not n.endswith("-9.9.9" + f) for n in names) >= 1


@pytest.mark.parametrize("damage", ["flip", "truncate", "meta", "missing", "shape"])
def test_a_corrupt_entry_is_rebuilt_not_trusted(tmp_path, cache, damage):
    s = load_scene("grid:cow:1x1")
    p = formats.save(s, tmp_path / "g.ply")
    good = load_scene(str(p))
    e = scene_cache.entry_path(scene_cache.digest_of(p))
    f = e / "faces.npy"
    if damage == "flip":
        data = bytearray(f.read_bytes())
        data[-5] ^= 0x40
        f.write_bytes(bytes(data))
    elif damage == "truncate":
        f.write_bytes(f.read_bytes()[:-100])
    elif damage == "meta":
        (e / "meta.json").write_text("{not json")
    elif damage == "missing":
        (e / "vertices.npy").unlink()
    else:
        meta = json.loads((e / "meta.json").read_text())
        meta["faces"]["shape"] = [1, 3]
        (e / "meta.json").write_text(json.dumps(meta))
    again = load_scene(str(p))
    assert np.array_equal(again.vertices, good.vertices) and np.array_equal(again.faces, good.faces)
    third = scene_cache.load(scene_cache.digest_of(p))  # rebuilt entry is whole again
    assert third is not None and np.array_equal(third[1], good.faces)


def test_an_unwritable_cache_leaves_loading_as_it_was(tmp_path, monkeypatch):
    ro = tmp_path / "ro"
    ro.write_text("a file, so no folder can be made under it")
    monkeypatch.setenv("RTBENCH_SCENE_CACHE", str(ro / "cache"))
    monkeypatch.setattr(scene_cache, "MIN_BYTES", 0)
    s = load_scene("grid:cow:1x1")
    p = formats.save(s, tmp_path / "g.ply")
    assert load_scene(str(p)).n_triangles == s.n_triangles


def test_no_temporary_left_and_entry_atomic(tmp_path, cache, monkeypatch):
    s = load_scene("grid:cow:1x1")
    p = formats.save(s, tmp_path / "g.ply")

    def boom(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(np, "save", boom)
    assert load_scene(str(p)).n_triangles == s.n_triangles
    assert not [x for x in cache.iterdir() if x.name.startswith(".")]  # nothing half-written kept
    assert not scene_cache.entry_path(scene_cache.digest_of(p)).exists()


def test_digest_is_remembered_until_the_file_changes(tmp_path, cache, monkeypatch):
    p = tmp_path / "f.bin"
    p.write_bytes(b"abc")
    d1 = scene_cache.digest_of(p)
    calls = []
    real = scene_cache.file_digest
    monkeypatch.setattr(scene_cache, "file_digest", lambda q: calls.append(q) or real(q))
    assert scene_cache.digest_of(p) == d1 and not calls
    p.write_bytes(b"abd")
    os.utime(p, ns=(1, 1))
    assert scene_cache.digest_of(p) != d1 and calls


def test_binary_stl_reader_equals_trimesh_and_ascii_goes_to_trimesh(tmp_path, nocache):
    import trimesh

    s = load_scene("grid:cow:2x1")
    p = formats.save(s, tmp_path / "g.stl")
    v, f = stl.read_binary(p, str(p))
    t = trimesh.load(str(p), file_type="stl", process=False)
    assert np.array_equal(v, np.asarray(t.vertices, np.float32)) and np.array_equal(f, t.faces)
    asc = tmp_path / "a.stl"
    asc.write_text("solid x\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 0\n"
                   "endloop\nendfacet\nendsolid x\n", encoding="utf-8")
    assert stl.read_binary(asc, str(asc)) is None
    assert load_scene(str(asc)).n_triangles == 1
    cut = tmp_path / "cut.stl"
    cut.write_bytes(p.read_bytes()[:-7])  # the count says more facets than the file holds
    with pytest.raises(RtbenchError, match="truncated binary STL"):
        stl.read_binary(cut, str(cut))



def _binary_stl(count: int, facets: int, tail: bytes = b"", head: bytes = b"") -> bytes:
    rec = np.zeros(facets, stl.RECORD)
    rec["v"] = [[0, 0, 0], [1, 0, 0], [0, 1, 0]]
    return head.ljust(80, b"\0") + count.to_bytes(4, "little") + rec.tobytes() + tail


@pytest.mark.parametrize("name, data, says", [
    ("zero", _binary_stl(0, 2), "its header promises 0 facets (84 bytes), the file has 184 bytes"),
    ("small", _binary_stl(1, 2), "its header promises 1 facets (134 bytes), the file has 184 bytes"),
    ("trailing", _binary_stl(2, 2, b"xyz"), "its header promises 2 facets (184 bytes), the file has 187 bytes"),
    ("named", _binary_stl(1, 3, head=b"solid exported by a tool"), "promises 1 facets (134 bytes), the file has 234"),
    ("cut", _binary_stl(5, 2), "truncated binary STL: its header promises 5 facets (334 bytes), the file has 184"),
])
def test_a_binary_stl_of_the_wrong_size_says_so(tmp_path, nocache, name, data, says):
    """A binary STL whose facet count disagrees with its size, either way: one line saying so (trimesh
    tries such a file as text, and without charset_normalizer says that module is missing)."""
    p = tmp_path / f"{name}.stl"
    p.write_bytes(data)
    msg = _err(p)
    assert msg.startswith(f"{p}: ") and says in msg and "\n" not in msg, msg
    assert "binary STL" in msg and "charset" not in msg and "Module" not in msg, msg


@pytest.mark.parametrize("name, data, says", [
    ("latin1", "solid caf\xe9\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 0\n"
               "endloop\nendfacet\nendsolid\n".encode("latin-1"), "not UTF-8 text (byte 0xe9 on line 1)"),
    ("junk", bytes(range(128, 256)) * 2, "not UTF-8 text (byte 0x80 on line 1)"),
])
def test_an_stl_neither_binary_nor_utf8_text_says_so(tmp_path, nocache, name, data, says):
    """No NUL byte and a size its count does not give: not binary; then the text must be UTF-8 (as an
    OBJ file's must), else one line naming the byte (not trimesh's missing charset_normalizer)."""
    p = tmp_path / f"{name}.stl"
    p.write_bytes(data)
    msg = _err(p)
    assert msg.startswith(f"{p}: ") and says in msg and "\n" not in msg and "charset" not in msg, msg



def test_an_off_file_not_utf8_says_so(tmp_path, nocache):
    """The same class in OFF: trimesh's reader decodes the text, and without charset_normalizer says
    that package is missing."""
    p = tmp_path / "latin1.off"
    p.write_bytes("OFF\n# caf\xe9\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n".encode("latin-1"))
    msg = _err(p)
    assert msg == f"{p}: not UTF-8 text (byte 0xe9 on line 2), not an OFF file", msg

def test_an_empty_binary_stl_and_odd_ascii_ones_stay_one_line(tmp_path, nocache):
    """The same class, read well already: a header with no facets, ASCII files cut or odd."""
    cases = {
        "header-only.stl": (_binary_stl(0, 0), "no triangles"),
        "short.stl": (b"\0" * 50, "no triangles"),
        "ascii-cut.stl": (b"solid x\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\n", ""),
        "ascii-word.stl": (b"solid x\nfacet normal 0 0 1\nouter loop\nvertex 0 0 zero\nvertex 1 0 0\n"
                           b"vertex 0 1 0\nendloop\nendfacet\nendsolid x\n", ""),
        "ascii-nan.stl": (b"solid x\nfacet normal 0 0 1\nouter loop\nvertex 0 0 nan\nvertex 1 0 0\n"
                          b"vertex 0 1 0\nendloop\nendfacet\nendsolid x\n", "non-finite"),
    }
    for name, (data, says) in cases.items():
        p = tmp_path / name
        p.write_bytes(data)
        msg = _err(p)
        assert msg.startswith(f"{p}: ") and says in msg and "\n" not in msg and "charset" not in msg, (name, msg)


PLY_TRI = ("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
           "element face 1\nproperty list uchar {index} vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n")
OFF_TRI = "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n"


@pytest.mark.parametrize("name, text, index", [
    ("past-int32.ply", PLY_TRI.format(index="int") + "3 9999999999 1 2\n", "9999999999"),
    ("just-past.ply", PLY_TRI.format(index="int") + "3 0 2147483648 2\n", "2147483648"),
    ("past-int64.ply", PLY_TRI.format(index="int") + "3 0 1 99999999999999999999999\n", "99999999999999999999999"),
    ("three.ply", PLY_TRI.format(index="int") + "3 0 1 3\n", "3"),
    ("negative.ply", PLY_TRI.format(index="int") + "3 -1 1 2\n", "-1"),
    ("uint.ply", PLY_TRI.format(index="uint") + "3 4294967295 1 2\n", "4294967295"),
    ("past-int32.off", OFF_TRI + "3 9999999999 1 2\n", "9999999999"),
    ("past-int64.off", OFF_TRI + "3 0 1 99999999999999999999999\n", "99999999999999999999999"),
    ("three.off", OFF_TRI + "3 0 1 3\n", "3"),
    ("negative.off", OFF_TRI + "3 0 -1 2\n", "-1"),
])
def test_a_face_index_out_of_range_is_named_as_written(tmp_path, nocache, recwarn, caplog, name, text, index):
    """PLY and OFF count vertices from 0: the message names the index the file holds (trimesh's
    ASCII PLY reader casts 9999999999 to int32's -2147483648, and warns), and nothing else is printed."""
    p = tmp_path / name
    p.write_text(text)
    msg = _err(p)
    assert msg.startswith(f"{p}: face index out of range") and "\n" not in msg, msg
    assert f"names vertex {index};" in msg and "3 vertices" in msg, msg
    assert not recwarn.list and not caplog.records, ([str(w.message) for w in recwarn], caplog.text)


def test_from_arrays_names_the_index_it_was_given():
    from rtbench.core.scenes import from_arrays

    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
    for bad in (3, -1, 2**40):
        with pytest.raises(RtbenchError, match=rf"out of range \(a face names vertex {bad}; 3 vertices"):
            from_arrays("t", v, np.array([[0, 1, 2], [0, bad, 2]], np.int64))

def test_float32_vertices_are_validated_as_given():
    from rtbench.core.scenes import from_arrays

    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
    s = from_arrays("t", v, np.array([[0, 1, 2]], np.int32))
    assert np.shares_memory(s.vertices, v)  # no copy of a float32 mesh
    v2 = v.copy()
    v2[1, 0] = np.nan
    with pytest.raises(RtbenchError, match="vertex 2 has a non-finite"):
        from_arrays("t", v2, np.array([[0, 1, 2]]))
    v3 = v.copy()
    v3[2, 1] = -3e38
    with pytest.raises(RtbenchError, match="vertex 3 is beyond float32 range"):
        from_arrays("t", v3, np.array([[0, 1, 2]]))
