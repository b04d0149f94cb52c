"""What the fast text readers share (OFF, ASCII PLY, ASCII STL): plain decimals read straight to
float32 exactly as trimesh's parser and rtbench's rounding make them (parse_float32: Clinger's fast
path, a guard near float32 rounding boundaries, Python's float for what it leaves: settle), line
ends, and the body OFF and ASCII PLY have in common (read_body: V lines of three numbers, F lines
``3 a b c``). Each returns -1 or None for what it does not take: the general path reads the file.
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
def float_token(buf, i, n):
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


POW10 = np.array([10.0 ** k for k in range(23)])  # exact in float64
TWO53 = 1 << 53


@nb.njit(cache=True)
def parse_float32(buf, i, j):
    """(float32 value, ok) of the plain decimal buf[i:j]: ok False where the quick path cannot
    show that its value is float32(the correctly rounded float64), as trimesh computes it (more
    than 19 significant digits, a decimal exponent past +-22, a float64 within a few ulps of a
    float32 rounding boundary). Clinger's fast path: a mantissa below 2^53 times an exact power of
    ten is one correctly rounded operation."""
    neg = buf[i] == 45
    i = _skip_sign(buf, i, j)
    m = np.uint64(0)
    nd = 0  # significant digits in m
    e10 = 0
    inexact = False
    frac = False
    while i < j and buf[i] != 101 and buf[i] != 69:
        c = buf[i]
        i += 1
        if c == 46:
            frac = True
            continue
        d = c - 48
        if nd < 19:
            m = m * np.uint64(10) + np.uint64(d)
            if m > 0:
                nd += 1
            if frac:
                e10 -= 1
        else:  # a digit past 19 significant ones: dropped
            if d != 0:
                inexact = True
            if not frac:
                e10 += 1
    if i < j:  # the exponent
        i += 1
        eneg = buf[i] == 45
        i = _skip_sign(buf, i, j)
        e = 0
        while i < j:
            if e < 100000:
                e = e * 10 + (buf[i] - 48)
            i += 1
        e10 += -e if eneg else e
    if m == 0:
        return np.float32(-0.0 if neg else 0.0), True
    if inexact or e10 < -22 or e10 > 22:
        return np.float32(0.0), False
    x = np.float64(m)
    if e10 >= 0:
        x = x * POW10[e10]
    else:
        x = x / POW10[-e10]
    if neg:
        x = -x
    if m < TWO53:
        return np.float32(x), True
    lo = np.float32(x * (1.0 - 2.0 ** -50))
    hi = np.float32(x * (1.0 + 2.0 ** -50))
    if lo != hi:
        return np.float32(0.0), False
    return np.float32(x), True


@nb.njit(cache=True, inline="always")
def note(fb, k, i, j):
    """Note number k, the token buf[i:j] that parse_float32 left, for settle(); False where fb is full."""
    c = fb[0, 0] + 1
    if c >= fb.shape[0]:
        return False
    fb[0, 0] = c
    fb[c, 0] = k
    fb[c, 1] = i
    fb[c, 2] = j
    return True


@nb.njit(cache=True, inline="always")
def line_end(buf, i, n):
    """i at the line's end (n, or its newline) past spaces only, or -1."""
    while i < n and buf[i] == SP:
        i += 1
    if i < n and buf[i] != NL:
        return -1
    return i


@nb.njit(cache=True)
def numbers3(buf, i, n, out, o, fb):
    """Three plain decimals from i to the line's end (spaces between and after), into out[o:o+3]
    as parse_float32 reads them unless out is empty; a token it leaves is noted in fb for
    settle(). Returns i at the newline (or n), or -1."""
    for k in range(3):
        while i < n and buf[i] == SP:
            i += 1
        if i >= n or buf[i] == NL:
            return -1
        j = float_token(buf, i, n)
        if j < 0:
            return -1
        if out.shape[0]:
            v, ok = parse_float32(buf, i, j)
            out[o + k] = v
            if not ok and not note(fb, o + k, i, j):
                return -1
        i = j
    return line_end(buf, i, n)


@nb.njit(cache=True)
def _triangle(buf, i, n, nv, faces, f):
    """``3 a b c`` from i to the line's end, indices below nv, into faces[f]. Returns i at the
    newline (or n), or -1."""
    for k in range(4):
        while i < n and buf[i] == SP:
            i += 1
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
        elif v >= nv:
            return -1
        else:
            faces[f, k - 1] = v
    return line_end(buf, i, n)


@nb.njit(cache=True)
def _body(buf, start, nv, nf, verts, faces, fb):
    """From ``start`` (the first vertex line): check nv vertex lines and nf triangle lines, fill
    ``verts`` (flat float32, as numbers3 reads them) and ``faces``; returns 0, or -1 (not a plain
    file)."""
    n = buf.shape[0]
    i = start
    for line in range(nv + nf):
        if line < nv:
            i = numbers3(buf, i, n, verts, 3 * line, fb)
        else:
            i = _triangle(buf, i, n, nv, faces, line - nv)
        if i < 0:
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
    return 0



def read_body(path, header) -> tuple[np.ndarray, np.ndarray] | None:
    """A file whose ``header(bytes)`` gives (V, F, offset of the first vertex line) or None, then
    OFF's body (also an ASCII PLY's): V vertex lines, F triangle lines."""
    with open(path, "rb") as f:
        data = f.read()
    head = header(data)
    if head is None:
        return None
    nv, nf, start = head
    # no vertex or face, more than int32 counts, or shorter than its counts' lines ("0 0 0",
    # "3 0 0 0", the last newline may be missing): not plain, and no array is sized by a count
    # the file cannot hold
    if not (0 < nv <= MAX_COUNT and 0 < nf <= MAX_COUNT) or 6 * nv + 8 * nf - 1 > len(data) - start:
        return None
    buf = np.frombuffer(data, np.uint8)
    verts = np.empty((nv, 3), np.float32)
    faces = np.empty((nf, 3), np.int32)
    # a row a number at most; calloc'd, so only the rows used (a token in a hundred million, or
    # none) are memory
    fb = np.zeros((3 * nv + 1, 3), np.int64)
    if _body(buf, start, nv, nf, verts.reshape(-1), faces, fb) < 0:
        return None
    settle(verts.reshape(-1), fb, data)
    return (verts, faces) if in_float32_range(verts) else None



def in_float32_range(verts) -> bool:
    """False where a number came out inf (past float32's range): the general path reads the file
    as float64 and words it ("beyond float32 range"), as it does for the same file when small."""
    return bool(np.isfinite(verts.max()) and np.isfinite(verts.min()))  # no temporary array


def settle(flat, fb, data: bytes) -> None:
    """The numbers parse_float32 left (fb: count in fb[0, 0], rows of (index into flat, start, end) in
    data) read by Python's float, correctly rounded, then to float32."""
    with np.errstate(over="ignore"):  # past float32: inf (in_float32_range then says no)
        for k, i, j in fb[1:fb[0, 0] + 1]:
            flat[k] = np.float32(float(data[i:j]))
