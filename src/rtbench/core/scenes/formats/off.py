"""OFF files: trimesh's reader, checked for a truncated file (check_complete), and for big files
of the plainest kind a fast reader (trimesh's OFF reader splits every line into Python strings,
~770 host bytes a triangle; results/cpu-big-scenes/loading.json):

    OFF
    V F [E]
    x y z            V lines, three numbers each
    3 a b c          F lines, triangles of 0-based indices below V

with spaces between tokens, nothing after the last face but blank lines. One numba pass checks the
file is of that kind, reads the faces and reads the vertex numbers straight to float32 as
trimesh's parser and rtbench's rounding make them (scan.parse_float32; bit for bit,
tests/test_meshfiles.py). Anything else (comments, COFF or colours, polygons, tabs, CR, blank
lines between, a token that is not a plain decimal, a number past float32's range, an index out
of range, counts that disagree
with the lines: the scan takes spaces, newlines and plain numbers, nothing else) returns None:
trimesh then reads the file and words the errors, so this reader never rejects a file by itself
and a file it takes loads as trimesh loads it (tests/test_meshfiles.py).

Host memory while reading: the file's bytes, float32 vertices and int32 faces.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ...errors import RtbenchError
from . import general
from .scan import read_body


def read(path: Path, fmt: str, label: str, big: bool):
    got = read_file(path) if big else None
    if got is not None:
        return got
    try:
        verts, faces = general.load(path, fmt, label)
    except RtbenchError:
        check_indices(path, label)  # trimesh refuses an index out of range without naming it
        general.check_utf8(path, label, "not an OFF file")
        raise
    general.need_triangles(label, faces)
    check_complete(path, label)
    return verts, faces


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
    return int(parts[0]), int(parts[1]), end + 1


def read_file(path) -> tuple[np.ndarray, np.ndarray] | None:
    """(vertices float32 (V, 3), faces int32 (F, 3)) of a plain OFF file, or None (not plain)."""
    return read_body(path, _counts)


def _face_lines(path: Path):
    """(V, F, the face lines' tokens) as trimesh's reader sees the file: comments stripped, blank
    lines dropped (raises ValueError or IndexError for what it cannot follow)."""
    import re

    from trimesh.util import comment_strip, decode_text

    text = comment_strip(decode_text(path.read_bytes())).strip()
    lines = [ln for ln in (x.strip() for x in re.split("(?:COFF|OFF)", text, maxsplit=1)[-1].splitlines()) if ln]
    nv, nf = (int(x) for x in lines[0].split()[:2])  # trimesh read these already
    return nv, nf, [ln.split() for ln in lines[1 + nv:1 + nv + nf]]


def check_complete(path: Path, label: str) -> None:
    """An OFF file's header gives its counts, and trimesh's reader takes what lines there are: a
    truncated file would load as part of its mesh. The lines it read, seen as it saw them (comments
    stripped, blank lines dropped), must hold every face the header promises, each whole."""
    try:
        nv, nf, faces = _face_lines(path)
        short = [(i, len(t) - 1, int(t[0])) for i, t in enumerate(faces) if len(t) < 1 + int(t[0])]
    except (ValueError, IndexError) as e:  # what trimesh took and int() does not: say so, no traceback
        raise RtbenchError(f"{label}: could not be read as OFF ({type(e).__name__}: {general.short(e)})") from None
    if len(faces) < nf:
        raise RtbenchError(f"{label}: truncated OFF file: its header promises {nf} faces, {len(faces)} found")
    if short:
        i, got, want = short[0]
        raise RtbenchError(f"{label}: truncated OFF file: face {i + 1} of {nf} has {got} of its {want} indices")


def check_indices(path: Path, label: str) -> None:
    """The first face index outside 0..V-1, as written, is one line; silent where the file is
    broken some other way (the caller's error says how)."""
    try:
        nv, nf, faces = _face_lines(path)
        for i, t in enumerate(faces):
            for tok in t[1:1 + int(t[0])]:
                if tok.lstrip("+-").isdigit() and not 0 <= int(tok) < nv:
                    raise RtbenchError(f"{label}: face index out of range (face {i + 1} names vertex {tok}; "
                                       f"the file has {nv} {'vertex' if nv == 1 else 'vertices'}, counted from 0)")
    except RtbenchError:
        raise
    except Exception:  # noqa: BLE001  (decode_text's optional charset_normalizer, a count that is no number...)
        return
