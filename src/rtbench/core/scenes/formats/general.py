"""trimesh's reader, for the formats rtbench has no reader of its own for (glb, and any trimesh
reads: a suffix in READERS naming this module is all a new one needs) and for the files the fast
readers leave. A file of several meshes (a glTF scene graph, a PLY of parts) is flattened into one
triangle list with each node's transform applied."""

from __future__ import annotations

import codecs
import warnings
from pathlib import Path

import numpy as np

from ...errors import RtbenchError
from ..scene import out_of_range


def read(path: Path, fmt: str, label: str, big: bool = False):
    """(vertices, faces) of a mesh file through trimesh, flattened, transforms applied."""
    verts, faces = load(path, fmt, label)
    need_triangles(label, faces)
    return verts, faces


def need_triangles(label: str, faces) -> None:
    if faces.size == 0:
        raise RtbenchError(f"{label}: no triangles found (not a mesh, or faces missing)")



def check_utf8(path: Path, label: str, what: str, chunk: int = 1 << 24) -> None:
    """A text file trimesh decodes must be UTF-8: it guesses another encoding only with
    charset_normalizer, an optional package, and without it says that package is missing. One line
    naming the first other byte and its line, then ``what`` the file is not."""
    dec = codecs.getincrementaldecoder("utf-8")()
    lines = 1
    with open(path, "rb") as f:
        while True:
            data = f.read(chunk)
            try:
                dec.decode(data, final=not data)
            except UnicodeDecodeError as e:  # e.object: the bytes held over from the last chunk, then these
                at = e.start - (len(e.object) - len(data))
                lines += data.count(b"\n", 0, max(at, 0))
                raise RtbenchError(f"{label}: not UTF-8 text (byte 0x{e.object[e.start]:02x} on line {lines}), "
                                   f"{what}") from None
            if not data:
                return
            lines += data.count(b"\n")

def load(path: Path, fmt: str, label: str):
    """(vertices, faces) as trimesh reads the file, none at all allowed (the format's own checks
    come first: a cut file is said to be cut, not empty)."""
    import trimesh

    with warnings.catch_warnings():  # (numpy's, on a broken file's casts): the arrays are checked, one line says why
        warnings.simplefilter("ignore")
        return _load(trimesh, path, fmt, label)


def _load(trimesh, path: Path, fmt: str, label: str):
    what = fmt.upper()
    try:
        loaded = trimesh.load(str(path), file_type=fmt, process=False)
    except Exception as e:  # trimesh's readers raise many types on a broken file
        raise RtbenchError(f"{label}: could not be read as {what} ({type(e).__name__}: {short(e)})") from None
    try:
        if isinstance(loaded, trimesh.Scene):
            verts, faces = _flatten(loaded, trimesh, label, what)
        else:
            verts = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))))
            faces = np.asarray(getattr(loaded, "faces", np.zeros((0, 3), np.int64)))
        del loaded
    except RtbenchError:
        raise
    except Exception as e:  # noqa: BLE001
        raise RtbenchError(f"{label}: could not be read as {what} ({type(e).__name__}: {short(e)})") from None
    return verts, faces


def _flatten(scene, trimesh, label: str, what: str):
    """Every mesh instance of a trimesh Scene, its node's transform applied (as Scene.dump does),
    into one float64 vertex and int32 face array, filled in place (dump and concatenate make two
    more copies of a big mesh)."""
    parts = []
    for node in scene.graph.nodes_geometry:
        m, name = scene.graph[node]
        g = scene.geometry.get(name)
        if isinstance(g, trimesh.Trimesh) and len(g.faces):
            parts.append((np.asarray(m, np.float64), g, name))
    if not parts:
        raise RtbenchError(f"{label}: no triangles found (the {what} file holds no mesh)")
    nv = sum(len(g.vertices) for _, g, _ in parts)
    nf = sum(len(g.faces) for _, g, _ in parts)
    if nv > 2**31 - 1:
        raise RtbenchError(f"{label}: {nv} vertices: more than rtbench's int32 indices hold")
    verts = np.empty((nv, 3), np.float64)
    faces = np.empty((nf, 3), np.int32)
    v0 = f0 = 0
    for m, g, name in parts:
        v, f = np.asarray(g.vertices, np.float64), np.asarray(g.faces)
        if f.min() < 0 or f.max() >= len(v):  # offset into the next part's vertices it would pass the check
            raise out_of_range(label, f"a face of mesh '{name}'", f, len(v))
        out = verts[v0:v0 + len(v)]
        if np.array_equal(m, np.eye(4)):
            out[:] = v
        else:
            out[:] = trimesh.transformations.transform_points(v, m)
        np.add(f, v0, out=faces[f0:f0 + len(f)], casting="unsafe")
        v0, f0 = v0 + len(v), f0 + len(f)
    return verts, faces


def short(e: Exception) -> str:
    return str(e).splitlines()[0][:160] if str(e) else type(e).__name__
