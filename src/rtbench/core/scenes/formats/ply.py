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

A binary little-endian PLY with the same header (``format binary_little_endian 1.0``), at any
size, is read by numpy (read_binary): the vertex block straight into the float32 (V, 3) array, the
faces (a count and three indices, 13 bytes) in chunks into the int32 (F, 3) one, so host memory is
the two arrays and a chunk (trimesh holds the file, float64 vertices and int64 faces). A face of
another count, an index past int32, a double past float32's range: None, trimesh reads the file.
A file whose size is not its header's counts' is one line.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ...errors import RtbenchError
from . import general
from .scan import MAX_COUNT, read_body

FLOAT = (b"float", b"float32", b"double", b"float64")
COUNT = (b"uchar", b"uint8", b"char", b"int8")
INDEX = (b"int", b"int32", b"uint", b"uint32")
HEADER_MAX = 1 << 16
BINARY_CHUNK = 1 << 20  # faces (or double vertices) a read: bounded host memory beside the arrays
NUMPY = {b"float": "<f4", b"float32": "<f4", b"double": "<f8", b"float64": "<f8", b"uchar": "u1",
         b"uint8": "u1", b"char": "i1", b"int8": "i1", b"int": "<i4", b"int32": "<i4", b"uint": "<u4",
         b"uint32": "<u4"}
XYZ32 = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4")])


def read(path: Path, fmt: str, label: str, big: bool):
    got = read_binary(path, label)
    if got is None and big:
        got = read_file(path)  # (a binary PLY's header makes it None at once)
    if got is not None:
        return got
    verts, faces = general.load(path, fmt, label)
    check_counts(path, label, len(verts), len(faces))  # before "no triangles": a cut file is said to be cut
    general.need_triangles(label, faces)
    if faces.min() < 0 or faces.max() >= len(verts):
        check_ascii_indices(path, label, len(verts))  # the index as written, not trimesh's int32 of it
    return verts, faces


def _header(data: bytes, form: bytes = b"ascii", types: bool = False):
    """(V, F, offset of the body) of a plain PLY header of format ``form``, or None (the caller
    bounds the counts); with ``types``, then the x, y, z, count and index types as written."""
    end = data.find(b"\nend_header\n", 0, HEADER_MAX)
    if not data.startswith(b"ply\nformat " + form + b" 1.0\n") or end < 0:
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
    head = int(lines[0][2]), int(lines[4][2]), end + len(b"\nend_header\n")
    return head + (lines[1][1], lines[2][1], lines[3][1], lines[5][2], lines[5][3]) if types else head


def read_binary(path: Path, label: str) -> tuple[np.ndarray, np.ndarray] | None:
    """(vertices float32 (V, 3), faces int32 (F, 3)) of a plain binary little-endian PLY, as
    trimesh reads it; a one-line error for one whose size is not its header's counts' with
    triangles (trimesh: "PLY is unexpected length!"); None for anything else: trimesh reads it,
    and words the errors."""
    with open(path, "rb") as f:
        got = _header(f.read(HEADER_MAX), b"binary_little_endian", types=True)
        if got is None:
            return None
        nv, nf, start, *t = got
        if not (0 < nv <= MAX_COUNT and 0 < nf <= MAX_COUNT):
            return None
        vdt = np.dtype([(c, NUMPY[k]) for c, k in zip("xyz", t[:3])])
        fdt = np.dtype([("n", NUMPY[t[3]]), ("i", NUMPY[t[4]], 3)])
        want = start + nv * vdt.itemsize + nf * fdt.itemsize
        size = os.fstat(f.fileno()).st_size
        if size != want:
            f.seek(start + nv * vdt.itemsize)
            first = f.read(fdt["n"].itemsize)  # trimesh sizes every face by the first one's count
            if len(first) == fdt["n"].itemsize and np.frombuffer(first, fdt["n"])[0] != 3:
                return None
            what = "truncated binary PLY" if size < want else "binary PLY of the wrong size"
            raise RtbenchError(f"{label}: {what}: its header promises {nv} vertices and {nf} faces "
                               f"({want} bytes), the file has {size} bytes")
        f.seek(start)
        verts = np.empty((nv, 3), np.float32)
        if vdt == XYZ32:  # the block is the array
            if f.readinto(memoryview(verts).cast("B")) != verts.nbytes:
                return None  # the file changed under us; trimesh decides
        else:
            for s in range(0, nv, BINARY_CHUNK):
                rec = _records(f, vdt, min(BINARY_CHUNK, nv - s))
                if rec is None:
                    return None
                for j, c in enumerate("xyz"):
                    col = rec[c]
                    # non-finite or past 1e30: the general path reads float64 and words it
                    if not (np.isfinite(col).all() and np.abs(col).max() <= 1e30):
                        return None
                    verts[s:s + len(rec), j] = col
        faces = np.empty((nf, 3), np.int32)
        for s in range(0, nf, BINARY_CHUNK):
            rec = _records(f, fdt, min(BINARY_CHUNK, nf - s))
            if rec is None or (rec["n"] != 3).any():
                return None  # polygons: trimesh's reader
            idx = rec["i"]
            if idx.dtype.kind == "u" and idx.max() > MAX_COUNT:
                return None  # past int32: the general path names the index as written
            faces[s:s + len(rec)] = idx
    return verts, faces


def _records(f, dtype, k: int):
    data = f.read(k * dtype.itemsize)
    return np.frombuffer(data, dtype, count=k) if len(data) == k * dtype.itemsize else None


def write_binary(path, vertices, faces) -> Path:
    """A binary little-endian PLY of float32 x y z vertices and ``list uchar int vertex_indices``
    triangles (the common layout, read_binary's fastest case), written in chunks, atomically."""
    path = Path(path)
    v = np.ascontiguousarray(vertices, "<f4")
    fc = np.asarray(faces)
    head = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(v)}\nproperty float x\n"
            f"property float y\nproperty float z\nelement face {len(fc)}\n"
            "property list uchar int vertex_indices\nend_header\n").encode("ascii")
    fdt = np.dtype([("n", "u1"), ("i", "<i4", 3)])
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as out:
            out.write(head)
            out.write(memoryview(v).cast("B"))
            rec = np.empty(min(BINARY_CHUNK, len(fc)), fdt)
            rec["n"] = 3
            for s in range(0, len(fc), BINARY_CHUNK):
                k = min(BINARY_CHUNK, len(fc) - s)
                rec["i"][:k] = fc[s:s + k]
                out.write(rec[:k].data)
        os.replace(tmp, path)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise RtbenchError(f"{path}: cannot be written ({e.strerror})") from None
    return path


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
