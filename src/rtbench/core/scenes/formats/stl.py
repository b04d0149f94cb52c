"""STL files: a binary one read by numpy in chunks (read_binary, any size), trimesh's reader for
small ASCII ones, and for big ASCII files of the plainest kind a fast reader (trimesh's ASCII
reader lowers and splits the whole text: ~2,000 host bytes a triangle;
results/cpu-big-scenes/loading.json):

    solid [name]
      facet normal a b c
        outer loop
          vertex x y z            (three of them)
        endloop
      endfacet                    (any number of facets)
    endsolid [name]

in lower case, indented by spaces or not, blank lines anywhere, one solid. The file is read in
chunks, so host memory is the result (three unshared float32 corners a facet, as trimesh makes
them) and a few chunks, whatever the file's size. A numba pass a chunk checks each line and reads
the vertex numbers straight to float32 (scan.parse_float32: exactly trimesh's
float32(strtod); where its quick conversion cannot be shown to give that, Python's float).
Anything else (upper case, tabs, CR, several solids, a name holding a keyword, a token that is not
a plain decimal, a number past float32's range, a truncated file) returns None and trimesh reads the file and words the errors; a file
this reader takes loads as trimesh loads it (tests/test_meshfiles.py).
"""

from __future__ import annotations

import os
from pathlib import Path

import numba as nb
import numpy as np

from ...errors import RtbenchError
from . import general
from .scan import NL, SP, in_float32_range, line_end, numbers3, settle

CHUNK = 1 << 24  # bytes an ASCII read
RECORD = np.dtype([("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])  # 50 bytes a triangle
BINARY_CHUNK = 1 << 20  # triangles a read: bounded host memory beside the arrays
MIN_FACET_BYTES = 86  # "facet normal 0 0 0\nouter loop\n" + 3 x "vertex 0 0 0\n" + "endloop\nendfacet\n"
NAME_CHARS = np.zeros(256, np.bool_)  # what a solid's name may hold (others: trimesh reads the file)
NAME_CHARS[list(b"abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_.-")] = True
KEYWORDS = (b"solid", b"facet", b"normal", b"outer", b"loop", b"vertex")

FACET_NORMAL = np.frombuffer(b"facet normal", np.uint8).copy()
OUTER_LOOP = np.frombuffer(b"outer loop", np.uint8).copy()
VERTEX = np.frombuffer(b"vertex", np.uint8).copy()
ENDLOOP = np.frombuffer(b"endloop", np.uint8).copy()
ENDFACET = np.frombuffer(b"endfacet", np.uint8).copy()
ENDSOLID = np.frombuffer(b"endsolid", np.uint8).copy()

AFTER_END = 7  # the state after "endsolid": blank lines only


def read(path: Path, fmt: str, label: str, big: bool):
    """A binary STL by numpy in chunks (trimesh holds the whole file and float64 copies), a big
    plain ASCII one by read_file, the rest by trimesh."""
    got = read_binary(path, label)
    if got is None and big:
        got = read_file(path)
    if got is None:
        check_text(path, label)
        got = general.read(path, fmt, label)
    return got


@nb.njit(cache=True, inline="always")
def _word(buf, i, n, kw):
    """i past ``kw`` where buf[i:] starts with it and a space or the line's end follows, else -1."""
    m = kw.shape[0]
    if i + m > n:
        return -1
    for k in range(m):
        if buf[i + k] != kw[k]:
            return -1
    j = i + m
    if j < n and buf[j] != SP and buf[j] != NL:
        return -1
    return j


FALLBACK_MAX = 1 << 12  # tokens a chunk may send to Python's float; more: not plain


@nb.njit(cache=True)
def _scan(buf, n, state, out, o, fb):
    """Complete lines of buf[:n] from ``state`` (0 a facet or endsolid next, 1 outer loop, 2-4 a
    vertex, 5 endloop, 6 endfacet, 7 after endsolid), the vertex numbers into out from o on.
    Returns (state, o), state -1: not plain."""
    i = 0
    while i < n:
        while i < n and buf[i] == SP:
            i += 1
        if i >= n:
            break
        if buf[i] == NL:  # a blank line
            i += 1
            continue
        if state == 0:
            j = _word(buf, i, n, FACET_NORMAL)
            if j >= 0:
                i = numbers3(buf, j, n, out[:0], 0, fb)  # checked, not kept (trimesh's too)
                state = 1
            else:
                j = _word(buf, i, n, ENDSOLID)
                if j < 0:
                    return -1, o
                while j < n and buf[j] == SP:
                    j += 1
                while j < n and buf[j] != NL:  # its name
                    if not NAME_CHARS[buf[j]]:
                        return -1, o
                    j += 1
                i = j
                state = AFTER_END
        elif state == 1:
            i = _word(buf, i, n, OUTER_LOOP)
            state = 2
        elif state <= 4:
            j = _word(buf, i, n, VERTEX)
            if j < 0 or o + 3 > out.shape[0]:
                return -1, o
            i = numbers3(buf, j, n, out, o, fb)
            o += 3
            state += 1
        elif state == 5:
            i = _word(buf, i, n, ENDLOOP)
            state = 6
        elif state == 6:
            i = _word(buf, i, n, ENDFACET)
            state = 0
        else:
            return -1, o
        if i >= 0:
            i = line_end(buf, i, n)
        if i < 0:
            return -1, o
        i += 1
    return state, o


def _name_ok(name: bytes) -> bool:
    low = name.lower()
    return bool(NAME_CHARS[list(name)].all()) and not any(k in low for k in KEYWORDS)


def read_file(path) -> tuple[np.ndarray, np.ndarray] | None:
    """(vertices float32 (3F, 3), faces int32 (F, 3): three unshared corners a facet, in order) of
    a plain ASCII STL file, or None (not plain)."""
    size = os.path.getsize(path)
    cap = 3 * (size // MIN_FACET_BYTES + 1)
    verts = np.empty((cap, 3), np.float32)  # untouched rows cost no memory; shrunk at the end
    flat = verts.reshape(-1)
    fb = np.zeros((FALLBACK_MAX, 3), np.int64)
    o = 0
    state = 0
    with open(path, "rb") as f:
        first = f.readline(4096)
        if not first.startswith(b"solid") or not first.endswith(b"\n"):  # (a CR: not a name character)
            return None
        name = first[5:-1].strip(b" ")
        if first[5:6] not in (b" ", b"\n") or not _name_ok(name):
            return None
        rest = b""
        while True:
            chunk = f.read(CHUNK)
            data = rest + chunk
            if not chunk:
                if data and not data.endswith(b"\n"):
                    data += b"\n"  # the last line without its newline
                end = len(data)
            else:
                end = data.rfind(b"\n") + 1
            if end:  # (a tab or a CR anywhere fails the line scan: it takes spaces and newlines)
                fb[0, 0] = 0
                state, o = _scan(np.frombuffer(data, np.uint8), end, state, flat, o, fb)
                if state < 0:
                    return None
                settle(flat, fb, data)
            rest = data[end:]
            if not chunk:
                break
    rows = o // 3
    del flat  # no view of the buffer may outlive its shrinking
    if state != AFTER_END or rows == 0:  # (after endsolid, every facet is whole: rows % 3 == 0)
        return None
    verts.resize((rows, 3), refcheck=False)
    if not in_float32_range(verts):
        return None
    return verts, np.arange(rows, dtype=np.int32).reshape(-1, 3)


def read_binary(path: Path, label: str):
    """(vertices float32 (3F, 3), faces int32 (F, 3)) of a binary STL, as trimesh reads it (three
    unshared corners a facet, in order); a one-line error for a binary file whose size is not its
    facet count's (short of it, or longer); None for anything else (ASCII STL, no facets): trimesh
    then reads it, and words the errors."""
    try:
        size = path.stat().st_size
        with open(path, "rb") as f:
            head = f.read(84)
            if len(head) < 84:
                return None
            n = int.from_bytes(head[80:84], "little")
            want = 84 + 50 * n
            if want != size and b"\0" in head + f.read(4096):
                # binary (an ASCII STL holds no NUL), its size not its facet count's: trimesh would
                # try it as text and say something about text encodings
                what = "truncated binary STL" if size < want else "binary STL of the wrong size"
                raise RtbenchError(f"{label}: {what}: its header promises {n} facets ({want} bytes), "
                                   f"the file has {size} bytes")
            if n == 0 or want != size or 3 * n > 2**31 - 1:
                return None
            verts = np.empty((3 * n, 3), np.float32)
            for s in range(0, n, BINARY_CHUNK):
                k = min(BINARY_CHUNK, n - s)
                rec = np.frombuffer(f.read(50 * k), RECORD, count=k)
                verts[3 * s:3 * (s + k)] = rec["v"].reshape(-1, 3)
    except OSError as e:
        raise RtbenchError(f"{label}: cannot be read ({e.strerror})") from None
    except ValueError:  # a short read: the file changed under us; trimesh decides
        return None
    return verts, np.arange(3 * n, dtype=np.int32).reshape(n, 3)


def check_text(path: Path, label: str) -> None:
    """A file read_binary left to trimesh: a binary STL of the right size (no facets), or text,
    which must be UTF-8 (general.check_utf8)."""
    with open(path, "rb") as f:
        head = f.read(84)
    if len(head) == 84 and 84 + 50 * int.from_bytes(head[80:84], "little") == path.stat().st_size:
        return
    general.check_utf8(path, label, "not an ASCII STL; nor a binary one (its size is not its facet count's)")
