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
"""

from __future__ import annotations

import re

import numpy as np

from .errors import RtbenchError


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
