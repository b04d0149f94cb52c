"""rtbench's own Wavefront OBJ reader: the geometry statements only (``v`` and ``f``).

One reader that both checks and parses, so no pre-check can read a file differently from the
parser (issue 14.3: trimesh split lines on vertical tab, form feed and a lone CR where the old
guard did not, and a 70-byte file made it allocate gigabytes). What it reads, as the OBJ spec says:

- lines end in LF, CRLF or a lone CR; a line ending in a backslash continues on the next;
- ``#`` starts a comment, at the start of a line or after a statement;
- statements may be indented, and their fields are separated by any whitespace (spaces, tabs,
  vertical tab, form feed);
- ``v x y z [w]`` (or ``v x y z r g b``): the first three numbers are the position;
- ``f`` with three or more references ``v``, ``v/vt``, ``v//vn`` or ``v/vt/vn``; a polygon is
  split into a fan of triangles (v0, vi, vi+1); a positive index counts from 1, a negative one
  back from the last vertex read so far (so ``f -3 -2 -1`` is the three vertices just above);
  index 0 is out of range; texture and normal references are syntax-checked, not used;
- every other statement (vt, vn, o, g, s, usemtl, mtllib, l, p, curves, ...) is ignored.

Each fault is one RtbenchError naming the file and the line.

Big files: a fast reader (read_file) for OBJ files of the plainest kind: ``v x y z`` and
``f a b c`` lines, comments and blank lines, nothing else (issue 18: an 80 MB, 2M-triangle OBJ in
seconds, not the 17 s of parse).

One numba pass over the bytes checks that the file is of that kind, copies the vertex numbers
into one buffer and reads the face indices (relative indices count back from the vertices read so
far, as the OBJ spec says); numpy's own float parser (np.fromstring, correctly rounded, as
trimesh uses) then reads the numbers. Anything else (vt/vn/groups, polygons, slashes, tabs, CR,
indentation, a non-number, an index out of range, ...) returns None and parse reads the file,
which also words the errors: this reader never rejects a file by itself.

Host memory while reading: the file's bytes, the vertex-number text (at most the v lines'
bytes), float64 vertices and int32 faces: about 80 bytes a triangle for a typical file.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numba as nb
import numpy as np

from ...errors import RtbenchError
from ..scene import DEFAULT_COLOR, Scene, check_path, from_arrays


def _lines(text: str) -> list[str]:
    """Logical lines: CRLF and lone CR made LF, a line ending in a backslash joined with the next
    (an empty line stands in for each joined one, so line numbers stay the file's)."""
    if "\r" in text:
        text = text.replace("\r\n", "\n").replace("\r", "\n")
    lines = text.split("\n")
    if "\\" not in text:
        return lines
    out: list[str] = []
    i = 0
    while i < len(lines):
        cur, n = lines[i], 1
        while cur.rstrip(" \t").endswith("\\") and i + n < len(lines):
            cur = cur.rstrip(" \t")[:-1] + " " + lines[i + n]
            n += 1
        out.append(cur)
        out.extend([""] * (n - 1))
        i += n
    return out


_TAIL = re.compile(r"[+-]?\d*(?:/[+-]?\d*)?")  # what may follow "v/": vt, vt/vn, /vn


def _vref(ref: str, label: str, lineno: int) -> str:
    """The vertex part of v/vt, v//vn or v/vt/vn (the others syntax-checked, not used)."""
    v, _, tail = ref.partition("/")
    if not _TAIL.fullmatch(tail):
        raise RtbenchError(f"{label}: line {lineno}: '{ref}' is not v, v/vt, v//vn or v/vt/vn")
    return v


def _as_int(tok) -> int | None:
    """An index as the bulk conversion below reads it (numpy's int64), else None."""
    if isinstance(tok, int):
        return tok
    try:
        return int(np.array([tok], dtype=np.int64)[0])
    except OverflowError:  # a whole number, only too big for int64
        return int(tok)
    except (ValueError, TypeError):
        return None


def parse(text: str, label: str) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3) float64, faces (F, 3) int64, 0-based) of an OBJ file's text.

    One pass over the lines collects the tokens; numbers are converted in bulk afterwards (the
    rare bad token is then found one by one, to name its line)."""
    coords: list[str] = []  # x y z of every vertex, as written
    vline: list[int] = []  # line of each vertex
    refs: list = []  # 1-based vertex index of each triangle corner: the token, or an int resolved here
    fline: list[int] = []  # line of each triangle
    nv = 0
    for lineno, line in enumerate(_lines(text), 1):
        if "#" in line:
            line = line[: line.index("#")]
        parts = line.split()
        if not parts:
            continue
        key = parts[0]
        if key == "v":
            if len(parts) < 4:
                raise RtbenchError(f"{label}: line {lineno}: a vertex needs 3 coordinates, got {len(parts) - 1}")
            coords += parts[1:4]
            vline.append(lineno)
            nv += 1
        elif key == "f":
            vs = parts[1:]
            n = len(vs)
            if n < 3:
                raise RtbenchError(f"{label}: line {lineno}: a face needs at least 3 vertices, got {n}")
            if "/" in line:
                vs = [_vref(r, label, lineno) for r in vs]
            if "-" in line:  # relative indices count back from the vertices read so far
                vs = [_relative(r, nv, label, lineno) for r in vs]
            if n == 3:
                refs += vs
                fline.append(lineno)
            else:  # a polygon: a fan around its first vertex
                for k in range(1, n - 1):
                    refs += (vs[0], vs[k], vs[k + 1])
                    fline.append(lineno)
    try:
        vertices = np.array(coords, dtype=np.float64).reshape(-1, 3)
    except ValueError:
        for k, tok in enumerate(coords):  # name the first one that is not a number
            try:
                np.array([tok], dtype=np.float64)
            except ValueError:
                raise RtbenchError(f"{label}: line {vline[k // 3]}: vertex coordinate '{tok}' is not a number") from None
        raise RtbenchError(f"{label}: a vertex coordinate is not a number") from None
    try:
        one_based = np.array(refs, dtype=np.int64)
        bad = np.flatnonzero((one_based < 1) | (one_based > nv))
    except (ValueError, OverflowError, TypeError):
        one_based, bad = None, range(len(refs))
    for k in bad:  # the first bad corner, named with its line
        i = _as_int(refs[k]) if one_based is None else int(one_based[k])
        if i is not None and 1 <= i <= nv:
            continue
        line = fline[k // 3]
        if i is None:
            raise RtbenchError(f"{label}: line {line}: vertex index '{refs[k]}' is not a number")
        raise _out_of_range(label, line, i, "OBJ counts vertices from 1" if i == 0 else None, nv)
    return vertices, (one_based - 1).reshape(-1, 3)


def _relative(tok: str, nv: int, label: str, lineno: int):
    """A negative index resolved against the nv vertices read so far (1-based); others unchanged."""
    if not tok.startswith("-"):
        return tok
    i = _as_int(tok)
    if i is None:
        raise RtbenchError(f"{label}: line {lineno}: vertex index '{tok}' is not a number")
    if nv + i < 0:
        raise _out_of_range(label, lineno, i, f"only {nv} {_vertices(nv)} come before it")
    return nv + i + 1


def _vertices(n: int) -> str:
    return "vertex" if n == 1 else "vertices"


def _out_of_range(label, lineno, i, why, nv=None) -> RtbenchError:
    if why is None:
        why = f"the file has {nv} {_vertices(nv)}"
    return RtbenchError(f"{label}: face index out of range (line {lineno} names vertex {i}; {why})")


def read_text(path: Path, label: str) -> str:
    """The file as text: UTF-8 (a BOM allowed), no NUL bytes; else a one-line error."""
    try:
        data = path.read_bytes()
    except OSError as e:
        raise RtbenchError(f"{label}: cannot be read ({e.strerror})") from None
    if not data.strip():
        raise RtbenchError(f"{label}: empty file")
    nul = data.find(b"\0")
    if nul >= 0:
        raise RtbenchError(f"{label}: binary data (NUL byte at offset {nul}), not a text OBJ file")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        line = data.count(b"\n", 0, e.start) + 1
        raise RtbenchError(
            f"{label}: not UTF-8 text (byte 0x{data[e.start]:02x} on line {line}), not a text OBJ file"
        ) from None


def load_obj(path: str | os.PathLike, name: str | None = None, color=DEFAULT_COLOR) -> Scene:
    """An OBJ file read by parse (polygons as fans), validated."""
    path = Path(path)
    label = str(path)
    check_path(path, label)
    verts, faces = read_own(path, label)
    return from_arrays(name or path.stem, verts, faces, color, source=label)


def read(path: Path, fmt: str, label: str, big: bool):
    got = read_file(path) if big else None
    return got if got is not None else read_own(path, label)


def read_own(path: Path, label: str):
    """(vertices, faces) of an OBJ file by parse, its host memory checked first."""
    from ...memory import OBJ_BYTES_PER_FILE_BYTE, check_host

    check_host(label, OBJ_BYTES_PER_FILE_BYTE * path.stat().st_size,
               f" to read (about {OBJ_BYTES_PER_FILE_BYTE} times the file's size)")
    verts, faces = parse(read_text(path, label), label)
    if faces.size == 0:
        raise RtbenchError(f"{label}: no triangles found (not a mesh, or faces missing)")
    return verts, faces


# The fast reader of big plain files

SP, NL, HASH = 32, 10, 35


@nb.njit(cache=True, inline="always")
def _num_char(c):
    return (48 <= c <= 57) or c == 43 or c == 45 or c == 46 or c == 101 or c == 69  # 0-9 + - . e E


@nb.njit(cache=True)
def _count(buf):
    """(ok, v lines, f lines, bytes of v lines) in one pass; ok False: not a plain file."""
    n = buf.shape[0]
    nv = nf = vbytes = 0
    i = 0
    while i < n:
        c = buf[i]
        if c == NL:
            i += 1
            continue
        if c == HASH:  # a comment to the end of its line
            while i < n and buf[i] != NL:
                if buf[i] == 13 or buf[i] == 92:  # CR or a backslash (trimesh joins such lines)
                    return False, 0, 0, 0
                i += 1
            continue
        if i + 1 >= n or buf[i + 1] != SP or (c != 118 and c != 102):  # "v " or "f "
            return False, 0, 0, 0
        s = i
        while i < n and buf[i] != NL:
            i += 1
        if c == 118:
            nv += 1
            vbytes += i - s
        else:
            nf += 1
    return True, nv, nf, vbytes


@nb.njit(cache=True)
def _fill(buf, nv, nf, vbytes, text, faces):
    """Fill ``text`` (the v lines' numbers, space separated) and ``faces`` (0-based); returns the
    bytes of text used, or -1: not a plain file after all (a token of the wrong kind or count,
    an index out of range)."""
    n = buf.shape[0]
    i = 0
    t = 0
    vseen = 0
    fi = 0
    while i < n:
        c = buf[i]
        if c == NL:
            i += 1
            continue
        if c == HASH:
            while i < n and buf[i] != NL:
                i += 1
            continue
        i += 2  # "v " / "f "
        k = 0  # tokens on this line
        while True:
            while i < n and buf[i] == SP:
                i += 1
            if i >= n or buf[i] == NL:
                break
            if k == 3:
                return -1
            if c == 118:
                while i < n and buf[i] != SP and buf[i] != NL:
                    if not _num_char(buf[i]):
                        return -1
                    text[t] = buf[i]
                    t += 1
                    i += 1
                text[t] = SP
                t += 1
            else:
                neg = False
                if buf[i] == 45 or buf[i] == 43:
                    neg = buf[i] == 45
                    i += 1
                v = 0
                digits = 0
                while i < n and buf[i] != SP and buf[i] != NL:
                    d = buf[i] - 48
                    if d < 0 or d > 9 or digits >= 10:
                        return -1
                    v = v * 10 + d
                    digits += 1
                    i += 1
                if digits == 0 or v == 0:
                    return -1
                idx = vseen - v if neg else v - 1
                if idx < 0 or idx >= nv:
                    return -1
                faces[fi, k] = idx
            k += 1
        if k != 3:
            return -1
        if c == 118:
            vseen += 1
        else:
            fi += 1
    return t


def read_file(path) -> tuple[np.ndarray, np.ndarray] | None:
    """(vertices float64 (V, 3), faces int32 (F, 3)) of a plain OBJ file, or None (not plain)."""
    with open(path, "rb") as f:
        data = f.read()
    if b"\r" in data or b"\t" in data or b"\\" in data or b"\0" in data:
        return None
    buf = np.frombuffer(data, np.uint8)
    ok, nv, nf, vbytes = _count(buf)
    if not ok or nv == 0 or nf == 0:
        return None
    text = np.empty(vbytes, np.uint8)
    faces = np.empty((nf, 3), np.int32)
    t = _fill(buf, nv, nf, vbytes, text, faces)
    del buf, data  # the file's bytes go before the numbers are read
    if t < 0:
        return None
    s = text[:t].tobytes()
    del text
    try:
        v = np.fromstring(s, dtype=np.float64, sep=" ")
    except ValueError:  # a token numpy cannot read as a number: the general path says which
        return None
    if v.shape[0] != 3 * nv:
        return None
    return v.reshape(nv, 3), faces
