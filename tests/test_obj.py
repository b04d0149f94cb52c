"""rtbench's OBJ reader (rtbench.core.scenes.formats.obj) against hand-made expected triangles (issue 14.3-14.5):
a mesh both backends get wrong the same way passes `compare`, so the geometry itself is checked."""

from __future__ import annotations

import time

import numpy as np
import pytest

from rtbench.core.scenes.formats import obj
from rtbench.core.errors import RtbenchError
from rtbench.core.scenes.formats.obj import load_obj

A = [(-2, 0, 0), (-1, 0, 0), (-1.5, 1, 0)]
B = [(1, 0, 0), (2, 0, 0), (1.5, 1, 0)]
TRI = "v 0 0 0\nv 1 0 0\nv 0 1 0\n"
ONE = [[(0, 0, 0), (1, 0, 0), (0, 1, 0)]]


def tris(text: str | bytes, tmp_path) -> np.ndarray:
    p = tmp_path / "m.obj"
    p.write_bytes(text if isinstance(text, bytes) else text.encode())
    return load_obj(p).triangles.astype(np.float64)


def test_negative_indices_count_back_from_the_vertices_read_so_far(tmp_path):
    # issue 14.4: both faces are "-3 -2 -1", each meaning the three vertices just above it
    text = "v -2 0 0\nv -1 0 0\nv -1.5 1 0\nf -3 -2 -1\nv 1 0 0\nv 2 0 0\nv 1.5 1 0\nf -3 -2 -1\n"
    np.testing.assert_array_equal(tris(text, tmp_path), [A, B])


def test_negative_and_positive_mixed_and_forward_references(tmp_path):
    text = "v -2 0 0\nv -1 0 0\nf 1 -1 3\nv -1.5 1 0\n"
    np.testing.assert_array_equal(tris(text, tmp_path), [A])


WHITESPACE = {  # issue 14.5: every one of these is the one triangle ONE
    "indented f": TRI + "   f 1 2 3\n",
    "tab after f": TRI + "f\t1\t2\t3\n",
    "indented and tabbed everything": "\tv 0 0 0\n  v\t1 0 0\n v 0\t1\t0\n\t f 1  2\t 3 \n",
    "end-of-line comments": "v 0 0 0 # origin\nv 1 0 0#x\nv 0 1 0\nf 1 2 3 # the face\n# done\n",
    "CR-only endings": (TRI + "f 1 2 3\n").replace("\n", "\r"),
    "CRLF endings": (TRI + "f 1 2 3\n").replace("\n", "\r\n"),
    "no final newline": TRI + "f 1 2 3",
    "vertical tab and form feed inside a line": TRI + "f 1\x0b2\x0c3\n",
    "backslash continuation": TRI + "f 1 2 \\\n 3\n",
    "continued vertex": "v 0 \\\n0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",
    "v/vt": TRI + "vt 0 0\nf 1/1 2/1 3/1\n",
    "v//vn": TRI + "vn 0 0 1\nf 1//1 2//1 3//1\n",
    "v/vt/vn": TRI + "vt 0 0\nvn 0 0 1\nf 1/1/1 2/1/1 3/1/1\n",
    "negative v/vt/vn": TRI + "vt 0 0\nvn 0 0 1\nf -3/-1/-1 -2/-1/-1 -1/-1/-1\n",
    "a w coordinate and vertex colours": "v 0 0 0 1\nv 1 0 0 0.5 0.5 0.5\nv 0 1 0\nf 1 2 3\n",
    "other statements": "mtllib x.mtl\no a\ng b\ns 1\nusemtl m\n" + TRI + "l 1 2\np 1\nf 1 2 3\n",
    "BOM": "\ufeff" + TRI + "f 1 2 3\n",
}


@pytest.mark.parametrize("name", list(WHITESPACE))
def test_whitespace_comments_and_reference_forms(tmp_path, name):
    np.testing.assert_array_equal(tris(WHITESPACE[name], tmp_path), ONE)


def test_polygon_is_a_fan(tmp_path):
    text = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv -1 0.5 0\nf 1 2 3 4 5\n"
    v = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (-1, 0.5, 0)]
    np.testing.assert_array_equal(tris(text, tmp_path), [[v[0], v[1], v[2]], [v[0], v[2], v[3]], [v[0], v[3], v[4]]])


BAD = {  # text -> words of the one-line error
    # issue 14.3: a vertical tab hid the third reference from the old guard; trimesh read it
    # and allocated gigabytes. One reader, so it is simply an out-of-range index.
    "vertical tab before a huge index": (b"v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvn 0 0 1\nf 1/1/1 2/1/1\x0b33333331/1/1\n",
                                         "line 6 names vertex 33333331; the file has 3 vertices"),
    "form feed before a huge index": (TRI.encode() + b"f 1 2\x0c33333331\n", "names vertex 33333331"),
    "lone CR before a huge index": (TRI.encode() + b"f 1 2 3\rf 1 2 33333331\n", "line 5 names vertex 33333331"),
    "continuation before a huge index": (TRI.encode() + b"f 1 2 \\\n33333331\n", "line 4 names vertex 33333331"),
    "relative index before the first vertex": (b"f -1 -2 -3\nv 0 0 0\n", "only 0 vertices come before it"),
    "relative past the vertices so far": (b"v 0 0 0\nv 1 0 0\nf -1 -2 -3\nv 0 1 0\n", "names vertex -3"),
    "zero": (TRI.encode() + b"f 0 1 2\n", "counts vertices from 1"),
    "two-vertex face": (TRI.encode() + b"f 1 2\n", "at least 3 vertices"),
    "bad reference form": (TRI.encode() + b"f 1/2/3/4 2 3\n", "is not v, v/vt"),
    "bad texture index": (TRI.encode() + b"f 1/x 2 3\n", "is not v, v/vt"),
    "short vertex": (b"v 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "line 1: a vertex needs 3 coordinates"),
    "non-number coordinate": (b"v 0 0 0\nv 1 zero 0\nv 0 1 0\nf 1 2 3\n", "line 2: vertex coordinate 'zero'"),
    "non-number index": (TRI.encode() + b"\nf 1 2 three\n", "line 5: vertex index 'three' is not a number"),
}


@pytest.mark.parametrize("name", list(BAD))
def test_faults_are_one_line_naming_the_line(tmp_path, name):
    data, words = BAD[name]
    p = tmp_path / "bad.obj"
    p.write_bytes(data)
    t0 = time.perf_counter()
    with pytest.raises(RtbenchError) as e:
        load_obj(p)
    assert time.perf_counter() - t0 < 2, "refused at once, nothing sized by the index"
    msg = str(e.value)
    assert msg.startswith(f"{p}: ") and "\n" not in msg
    assert words in msg, msg


def test_line_numbers_survive_continuations_and_cr(tmp_path):
    # the fault is on the file's line 5 whatever the line endings and joins before it
    for text in ("v 0 \\\n0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n", "v 0 0 0\r\nv 1 0 0\r\nv 0 1 0\r\n\r\nf 1 2 9\r\n",
                 "v 0 0 0\rv 1 0 0\rv 0 1 0\r\rf 1 2 9\r"):
        with pytest.raises(RtbenchError, match="line 5 names vertex 9"):
            obj.parse(text, "m.obj")


@pytest.mark.parametrize("name", ["cow", "spot", "teapot", "homer", "stanford-bunny"])
def test_pinned_models_read_as_trimesh_reads_them(name):
    """The pinned models (plain v/f and v/vt files) give exactly trimesh's vertices and faces."""
    import io

    trimesh = pytest.importorskip("trimesh")
    from rtbench.core.scenes.models import find_model

    try:
        path = find_model(name)
    except RtbenchError as e:
        pytest.skip(str(e))
    text = path.read_text(encoding="utf-8-sig")
    v, f = obj.parse(text, str(path))
    m = trimesh.load(io.StringIO(text), file_type="obj", force="mesh", process=False, maintain_order=True)
    np.testing.assert_array_equal(f, np.asarray(m.faces))
    np.testing.assert_array_equal(v, np.asarray(m.vertices))


def test_the_fast_reader_of_big_plain_files_reads_as_this_one(tmp_path):
    """obj.read_file, the fast reader (issue 18), reads big plain v/f files instead: where it reads
    a file at all, it must read it exactly as this reader does (issue 14.3's class: two readers of one
    file that disagree), relative indices and comments included."""
    rng = np.random.default_rng(14)
    lines, nv = [], 0
    for i in range(30000):
        lines.append("v %.6g %.6g %.6e" % tuple(rng.uniform(-1, 1, 3)))
        nv += 1
        if nv >= 3 and i % 2 == 0:
            lines.append("f -1 -2 -3" if i % 6 == 0 else "f %d %d %d" % tuple(rng.integers(1, nv + 1, 3)))
        if i % 1000 == 0:
            lines += ["# a comment", ""]
    text = "\n".join(lines) + "\n"
    p = tmp_path / "plain.obj"
    p.write_text(text)
    got = obj.read_file(p)
    if got is None:
        pytest.skip("the fast reader declines this file (the general path reads it)")
    v, f = obj.parse(text, str(p))
    np.testing.assert_array_equal(np.asarray(got[1], np.int64), f)
    np.testing.assert_array_equal(np.asarray(got[0], np.float64), v)
