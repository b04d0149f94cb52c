"""PLY files: trimesh's reader, checked for a truncated file (check_counts), and for big ASCII
files of the plainest kind a fast reader (trimesh's ASCII reader makes an array a line: 6 s and
~700 host bytes a triangle for a 2M-triangle file):

    ply
    format ascii 1.0
    comment ...                                  (any number)
    element vertex V
    property float|double x / y / z              (exactly these three, in this order)
    element face F
    property list uchar|uint8 int|uint|int32|uint32 vertex_indices|vertex_index
    end_header

followed by OFF's body (scan.read_body: V lines of three numbers, F lines
``3 a b c``). Anything else (binary, other elements or properties, normals, colours, polygons, CR,
blank lines) returns None and trimesh reads the file. A file it takes loads as trimesh loads it:
numbers parsed as float64 and rounded to float32 (by trimesh for ``float`` properties, by
rtbench's loader for every vertex), indices the same (tests/test_meshfiles.py).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ...errors import RtbenchError
from . import general
from .scan import read_body

FLOAT = (b"float", b"float32", b"double", b"float64")
COUNT = (b"uchar", b"uint8", b"char", b"int8")
INDEX = (b"int", b"int32", b"uint", b"uint32")
HEADER_MAX = 1 << 16


def read(path: Path, fmt: str, label: str, big: bool):
    got = read_file(path) if big else None  # (a binary PLY's header makes it None at once)
    if got is not None:
        return got
    verts, faces = general.load(path, fmt, label)
    check_counts(path, label, len(verts), len(faces))  # before "no triangles": a cut file is said to be cut
    general.need_triangles(label, faces)
    if faces.min() < 0 or faces.max() >= len(verts):
        check_ascii_indices(path, label, len(verts))  # the index as written, not trimesh's int32 of it
    return verts, faces


def _header(data: bytes):
    """(V, F, offset of the body) of a plain ASCII PLY header, or None (read_with bounds the counts)."""
    end = data.find(b"\nend_header\n", 0, HEADER_MAX)
    if not data.startswith(b"ply\nformat ascii 1.0\n") or end < 0:
        return None
    if any(c in data[:end] for c in (b"\t", b"\r", b"#")):  # the header's words split by spaces only
        return None
    lines = [ln.split() for ln in data[:end].split(b"\n")[2:] if ln.split()[:1] != [b"comment"]]
    want = [(b"element", b"vertex", None), (b"property", FLOAT, b"x"), (b"property", FLOAT, b"y"),
            (b"property", FLOAT, b"z"), (b"element", b"face", None),
            (b"property", b"list", COUNT, INDEX, (b"vertex_indices", b"vertex_index"))]
    if len(lines) != len(want):
        return None
    for got, w in zip(lines, want):
        if len(got) != len(w):
            return None
        for g, x in zip(got, w):
            if x is None:
                if not g.isdigit() or len(g) > 10:
                    return None
            elif g not in (x if isinstance(x, tuple) else (x,)):
                return None
    return int(lines[0][2]), int(lines[4][2]), end + len(b"\nend_header\n")


def read_file(path) -> tuple[np.ndarray, np.ndarray] | None:
    """(vertices float32 (V, 3), faces int32 (F, 3)) of a plain ASCII PLY file, or None."""
    return read_body(path, _header)


def check_counts(path: Path, label: str, nv: int, nf: int) -> None:
    """An ASCII PLY's reader in trimesh drops the rows a truncated file lacks (its binary reader
    refuses the file): the loaded counts must reach the header's ``element`` counts (a polygon
    becomes two or more triangles, so the faces may exceed theirs, never fall short)."""
    with open(path, "rb") as f:
        head = f.read(1 << 16)
    end = head.find(b"end_header")
    counts = {}
    for ln in head[:max(end, 0)].splitlines():
        tok = ln.split()
        if len(tok) == 3 and tok[0] == b"element" and tok[2].isdigit():
            counts[tok[1].decode("ascii", "replace")] = int(tok[2])
    for what, got in (("vertex", nv), ("face", nf)):
        want = counts.get(what)
        if want is not None and got < want:
            raise RtbenchError(f"{label}: truncated PLY file: its header promises {want} {what} rows, {got} read")


def check_ascii_indices(path: Path, label: str, nv: int) -> None:
    """An ASCII PLY's face indices as written, rows as trimesh reads them (a line a row, the
    elements in the header's order): the first that is not a whole number in 0..nv-1 is one line
    (trimesh reads them as float64 and casts to int32: 9999999999 becomes -2147483648). Silent for
    a binary file, or one this cannot follow: the caller's check then words it."""
    data = path.read_bytes()
    end = data.find(b"end_header")
    nl = data.find(b"\n", end)
    if end < 0 or nl < 0:
        return
    elements = []  # (name, rows, [(list?, name)])
    is_ascii = False
    for ln in data[:end].decode("ascii", "replace").splitlines():
        tok = ln.split()
        if tok[:2] == ["format", "ascii"]:
            is_ascii = True
        elif tok[:1] == ["element"] and len(tok) == 3 and tok[2].isdigit():
            elements.append((tok[1], int(tok[2]), []))
        elif tok[:1] == ["property"] and len(tok) >= 3 and elements:
            elements[-1][2].append((tok[1] == "list", tok[-1]))
    if not is_ascii:
        return
    lines = data[nl + 1:].splitlines()
    row = 0
    for name, rows, props in elements:
        if name == "face":
            for k, ln in enumerate(lines[row:row + rows]):
                tok, at = ln.split(), 0
                for is_list, pname in props:
                    if not is_list:
                        at += 1
                        continue
                    if at >= len(tok) or not tok[at].isdigit():
                        return
                    n = int(tok[at])
                    for t in tok[at + 1:at + 1 + n] if pname in ("vertex_indices", "vertex_index") else ():
                        written = t.decode("ascii", "replace")
                        if not t.lstrip(b"+-").isdigit():
                            raise RtbenchError(f"{label}: face {k + 1} names vertex '{written}', not a whole number")
                        if not 0 <= int(t) < nv:
                            raise RtbenchError(f"{label}: face index out of range (face {k + 1} names vertex "
                                               f"{written}; the file has {nv} {'vertex' if nv == 1 else 'vertices'}, "
                                               "counted from 0)")
                    at += 1 + n
            return
        row += rows
