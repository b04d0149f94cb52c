"""A fast reader for big OBJ files of the plainest kind: ``v x y z`` and ``f a b c`` lines,
comments and blank lines, nothing else (issue 18: an 80 MB, 2M-triangle OBJ in seconds, not the
17 s of the general path).

One numba pass over the bytes checks that the file is of that kind, copies the vertex numbers
into one buffer and reads the face indices (relative indices count back from the vertices read so
far, as the OBJ spec says); numpy's own float parser (np.fromstring, correctly rounded, as
trimesh uses) then reads the numbers. Anything else (vt/vn/groups, polygons, slashes, tabs, CR,
indentation, a non-number, an index out of range, ...) returns None and the caller takes the
general path, which also words the errors: this reader never rejects a file by itself.

Host memory while reading: the file's bytes, the vertex-number text (at most the v lines'
bytes), float64 vertices and int32 faces: about 80 bytes a triangle for a typical file.
"""

from __future__ import annotations

import numba as nb
import numpy as np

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
def _read(buf, nv, nf, vbytes, text, faces):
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
    t = _read(buf, nv, nf, vbytes, text, faces)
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
