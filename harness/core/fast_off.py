"""A fast reader for big OFF files of the plainest kind (issue 18: trimesh's OFF reader splits every
line into Python strings, 33 s and ~770 host bytes a triangle for a 2M-triangle file):

    OFF
    V F [E]
    x y z            V lines, three numbers each
    3 a b c          F lines, triangles of 0-based indices below V

with spaces between tokens, nothing after the last face but blank lines. One numba pass checks the
file is of that kind and reads the faces; numpy's own float parser (np.fromstring, correctly
rounded, as rtbench.core.fast_obj uses) reads the vertex lines' numbers. Anything else (comments,
COFF or colours, polygons, tabs, CR, blank lines between, a token that is not a plain decimal, an
index out of range, counts that disagree with the lines) returns None: trimesh then reads the file
and words the errors, so this reader never rejects a file by itself and a file it takes loads as
trimesh loads it (tests/test_meshfiles.py).

Host memory while reading: the file's bytes, the vertex lines' text, float64 vertices and int32
faces: about 75 bytes a triangle for a mesh of shared vertices.
"""

from __future__ import annotations

import numba as nb
import numpy as np

SP, NL = 32, 10
MAX_COUNT = 2**31 - 1


@nb.njit(cache=True, inline="always")
def _digit(c):
    return 48 <= c <= 57


@nb.njit(cache=True, inline="always")
def _skip_digits(buf, i, n):
    while i < n and _digit(buf[i]):
        i += 1
    return i


@nb.njit(cache=True, inline="always")
def _skip_sign(buf, i, n):
    return i + 1 if i < n and (buf[i] == 43 or buf[i] == 45) else i


@nb.njit(cache=True)
def _float_token(buf, i, n):
    """The end of a plain decimal starting at i ([+-] digits [. digits] [e [+-] digits], at least
    one digit before the exponent), or -1."""
    i = _skip_sign(buf, i, n)
    j = _skip_digits(buf, i, n)
    digits = j - i
    if j < n and buf[j] == 46:
        k = _skip_digits(buf, j + 1, n)
        digits += k - j - 1
        j = k
    if digits == 0:
        return -1
    if j < n and (buf[j] == 101 or buf[j] == 69):
        e = _skip_sign(buf, j + 1, n)
        j = _skip_digits(buf, e, n)
        if j == e:
            return -1
    if j < n and buf[j] != SP and buf[j] != NL:
        return -1
    return j


@nb.njit(cache=True)
def _scan(buf, start, nv, nf, faces):
    """From ``start`` (the first vertex line): check nv vertex lines and nf triangle lines, fill
    ``faces``; returns the end of the vertex lines, or -1 (not a plain file)."""
    n = buf.shape[0]
    i = start
    vend = -1
    for line in range(nv + nf):
        if line == nv:
            vend = i
        k = 0  # tokens on this line
        while True:
            while i < n and buf[i] == SP:
                i += 1
            if i >= n or buf[i] == NL:
                break
            if line < nv:
                if k == 3:
                    return -1
                i = _float_token(buf, i, n)
                if i < 0:
                    return -1
            else:
                if k == 4:
                    return -1
                v = 0
                digits = 0
                while i < n and _digit(buf[i]):
                    if digits == 10:
                        return -1
                    v = v * 10 + (buf[i] - 48)
                    digits += 1
                    i += 1
                if digits == 0 or (i < n and buf[i] != SP and buf[i] != NL):
                    return -1
                if k == 0:
                    if v != 3:
                        return -1
                else:
                    if v >= nv:
                        return -1
                    faces[line - nv, k - 1] = v
            k += 1
        if k != (3 if line < nv else 4):
            return -1
        if i >= n:  # the last line without its newline
            if line != nv + nf - 1:
                return -1
        else:
            i += 1
    while i < n:  # only blank lines may follow
        if buf[i] != SP and buf[i] != NL:
            return -1
        i += 1
    return vend


def _counts(data: bytes):
    """(V, F, offset of the first vertex line) of an 'OFF' header line and a count line, or None."""
    if not data.startswith(b"OFF\n"):
        return None
    end = data.find(b"\n", 4, 4 + 64)
    if end < 0:
        return None
    parts = data[4:end].split(b" ")
    parts = [p for p in parts if p]
    if len(parts) not in (2, 3) or not all(p.isdigit() and len(p) <= 10 for p in parts):
        return None
    nv, nf = int(parts[0]), int(parts[1])
    if nv == 0 or nf == 0 or nv > MAX_COUNT or nf > MAX_COUNT:
        return None
    return nv, nf, end + 1


def read_file(path) -> tuple[np.ndarray, np.ndarray] | None:
    """(vertices float64 (V, 3), faces int32 (F, 3)) of a plain OFF file, or None (not plain)."""
    return read_with(path, _counts)


def read_with(path, header) -> tuple[np.ndarray, np.ndarray] | None:
    """A file whose ``header(bytes)`` gives (V, F, offset of the first vertex line) or None, then
    OFF's body (also an ASCII PLY's: rtbench.core.fast_ply): V vertex lines, F triangle lines."""
    with open(path, "rb") as f:
        data = f.read()
    head = header(data)
    if head is None or b"\r" in data or b"\t" in data or b"#" in data:
        return None
    nv, nf, start = head
    # shorter than its counts' lines ("0 0 0", "3 0 0 0", the last newline may be missing): not
    # plain, and no array is sized by a count the file cannot hold
    if 6 * nv + 8 * nf - 1 > len(data) - start:
        return None
    buf = np.frombuffer(data, np.uint8)
    faces = np.empty((nf, 3), np.int32)
    vend = _scan(buf, start, nv, nf, faces)
    if vend < 0:
        return None
    text = data[start:vend]  # the vertex lines alone; the file's bytes go before they are read
    del buf, data  # (the only reference: this frame read the file)
    try:
        v = np.fromstring(text, dtype=np.float64, sep=" ")
    except ValueError:
        return None
    if v.shape[0] != 3 * nv:  # every token was checked to be one number: a guard, not a path
        return None
    return v.reshape(nv, 3), faces
