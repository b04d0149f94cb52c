"""Any mesh file trimesh reads, as a validated Scene: .obj .ply .stl .glb .gltf .off (issue 18).

A file of several meshes (a glTF scene graph, a PLY of parts) is flattened into one triangle list
with each node's transform applied (trimesh's Scene.to_geometry). Every file passes the validation
OBJ files pass (rtbench.core.mesh.from_arrays: triangles, finite and in-range vertices, face
indices in range, not all degenerate), with the same one-line errors naming the file.

Big files: an OBJ of plain ``v``/``f`` lines is read by rtbench.core.fast_obj, a plain OFF file by
rtbench.core.fast_off, a plain ASCII PLY by rtbench.core.fast_ply (a binary PLY's header makes it
None at once: trimesh reads those quickly), a binary STL by numpy in chunks and an ASCII one by
rtbench.core.fast_stl; every validated
file of MIN_BYTES or more is kept in the scene cache (rtbench.core.scene_cache) and read back from
there as a memory map the next time, keyed by the file's SHA-256 and rtbench's version.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from . import scene_cache
from .errors import RtbenchError

SUFFIXES = (".obj", ".ply", ".stl", ".glb", ".gltf", ".off")
FAST_TEXT_BYTES = 1 << 20  # smaller text files (OBJ, OFF, ASCII PLY and STL) take the general path


def is_mesh_path(spec: str) -> bool:
    return spec.lower().endswith(SUFFIXES)


def _format(path: Path) -> str:
    suf = path.suffix.lower()
    if suf not in SUFFIXES:
        raise RtbenchError(f"{path}: unsupported mesh format '{path.suffix or '(none)'}'; valid: "
                           + ", ".join(SUFFIXES))
    return suf[1:]


def load_mesh(path, name: str | None = None, color=None, cache: bool = True):
    """The validated Scene of a mesh file (any of SUFFIXES), through the scene cache."""
    from .mesh import DEFAULT_COLOR, Scene, _check_path, from_arrays

    path = Path(path)
    label = str(path)
    color = tuple(color or DEFAULT_COLOR)
    _check_path(path, label)  # a folder, a FIFO (it would block the read), a device: one line
    fmt = _format(path)
    try:
        size = path.stat().st_size
    except OSError as e:
        raise RtbenchError(f"{label}: cannot be read ({e.strerror})") from None
    if size == 0:
        raise RtbenchError(f"{label}: empty file")
    name = name or path.stem
    digest = None
    if cache and size >= scene_cache.MIN_BYTES and scene_cache.cache_dir() is not None:
        try:
            digest = scene_cache.digest_of(path)
        except OSError as e:
            raise RtbenchError(f"{label}: cannot be read ({e.strerror})") from None
        hit = scene_cache.load(digest)
        if hit is not None:
            return Scene(name, hit[0], hit[1], color, label)
    scene = None
    if fmt == "stl":  # binary STL read by numpy in chunks (trimesh holds the whole file and float64 copies)
        got = read_binary_stl(path, label)
        if got is not None:
            scene = from_arrays(name, got[0], got[1], color, source=label)
            del got
    if scene is None and fmt in ("obj", "off", "ply", "stl") and size >= FAST_TEXT_BYTES:
        from . import fast_obj, fast_off, fast_ply, fast_stl

        try:
            got = {"obj": fast_obj, "off": fast_off, "ply": fast_ply, "stl": fast_stl}[fmt].read_file(path)
        except OSError as e:
            raise RtbenchError(f"{label}: cannot be read ({e.strerror})") from None
        if got is not None:
            scene = from_arrays(name, got[0], got[1], color, source=label)
            del got
    if scene is None:
        scene = _load_general(path, fmt, name, color, label)
    if digest is not None:
        scene_cache.store(digest, scene.vertices, scene.faces, label)
    return scene


def _load_general(path: Path, fmt: str, name: str, color, label: str):
    from .mesh import from_arrays, load_obj

    if fmt == "obj":
        return load_obj(path, name=name, color=color)
    v, f = read_trimesh(path, fmt, label)
    return from_arrays(name, v, f, color, source=label)


def read_trimesh(path: Path, fmt: str, label: str):
    """(vertices, faces) of a non-OBJ mesh file through trimesh, flattened, transforms applied."""
    import trimesh

    what = fmt.upper()
    if fmt == "gltf":
        _check_gltf_json(path, label)
    try:
        loaded = trimesh.load(str(path), file_type=fmt, process=False)
    except Exception as e:  # trimesh's readers raise many types on a broken file
        raise RtbenchError(f"{label}: could not be read as {what} ({type(e).__name__}: {_short(e)})") from None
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
        raise RtbenchError(f"{label}: could not be read as {what} ({type(e).__name__}: {_short(e)})") from None
    if fmt == "ply":  # before "no triangles": a cut file is said to be cut
        _check_ply_counts(path, label, len(verts), len(faces))
    if faces.size == 0:
        raise RtbenchError(f"{label}: no triangles found (not a mesh, or faces missing)")
    if fmt == "off":
        _check_off_complete(path, label)
    return verts, faces


def _check_ply_counts(path: Path, label: str, nv: int, nf: int) -> None:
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


def _check_gltf_json(path: Path, label: str) -> None:
    """trimesh's glTF reader, given a file that is not JSON, reads the folder's ``model.gltf``
    instead: a broken file would render another one. The file must be a JSON object first."""
    import json

    try:
        tree = json.loads(path.read_bytes())
    except (ValueError, UnicodeDecodeError) as e:
        raise RtbenchError(f"{label}: could not be read as GLTF (not JSON: {_short(e)})") from None
    if not isinstance(tree, dict):
        raise RtbenchError(f"{label}: could not be read as GLTF (its JSON is not an object)")


def _check_off_complete(path: Path, label: str) -> None:
    """An OFF file's header gives its counts, and trimesh's reader takes what lines there are: a
    truncated file would load as part of its mesh. The lines it read, seen as it saw them (comments
    stripped, blank lines dropped), must hold every face the header promises, each whole."""
    import re

    from trimesh.util import comment_strip, decode_text

    text = comment_strip(decode_text(path.read_bytes())).strip()
    lines = [ln for ln in (x.strip() for x in re.split("(?:COFF|OFF)", text, maxsplit=1)[-1].splitlines()) if ln]
    try:
        nv, nf = (int(x) for x in lines[0].split()[:2])  # trimesh read these already
        faces = lines[1 + nv:1 + nv + nf]
        short = [(i, len(t) - 1, int(t[0])) for i, t in enumerate(ln.split() for ln in faces) if len(t) < 1 + int(t[0])]
    except (ValueError, IndexError) as e:  # what trimesh took and int() does not: say so, no traceback
        raise RtbenchError(f"{label}: could not be read as OFF ({type(e).__name__}: {_short(e)})") from None
    if len(faces) < nf:
        raise RtbenchError(f"{label}: truncated OFF file: its header promises {nf} faces, {len(faces)} found")
    if short:
        i, got, want = short[0]
        raise RtbenchError(f"{label}: truncated OFF file: face {i + 1} of {nf} has {got} of its {want} indices")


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
            raise RtbenchError(f"{label}: face index out of range in mesh '{name}' (vertices: {len(v)}, "
                               f"indices {int(f.min()) + 1}..{int(f.max()) + 1})")
        out = verts[v0:v0 + len(v)]
        if np.array_equal(m, np.eye(4)):
            out[:] = v
        else:
            out[:] = trimesh.transformations.transform_points(v, m)
        np.add(f, v0, out=faces[f0:f0 + len(f)], casting="unsafe")
        v0, f0 = v0 + len(v), f0 + len(f)
    return verts, faces


STL_RECORD = np.dtype([("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])  # 50 bytes a triangle
STL_CHUNK = 1 << 20  # triangles a read: bounded host memory beside the arrays


def read_binary_stl(path: Path, label: str):
    """(vertices float32 (3F, 3), faces int32 (F, 3)) of a binary STL, as trimesh reads it (three
    unshared corners a facet, in order); a one-line error for a binary file shorter than its facet
    count; None for anything else (ASCII STL, trailing bytes): trimesh then reads it, and words the
    errors."""
    try:
        size = path.stat().st_size
        with open(path, "rb") as f:
            head = f.read(84)
            if len(head) < 84:
                return None
            n = int.from_bytes(head[80:84], "little")
            if n and 84 + 50 * n > size and b"\0" in head + f.read(4096):
                # binary (an ASCII STL holds no NUL) and short of its facet count: trimesh would try
                # it as text and say something about text encodings
                raise RtbenchError(f"{label}: truncated binary STL: its header promises {n} facets "
                                   f"({84 + 50 * n} bytes), the file has {size} bytes")
            if n == 0 or 84 + 50 * n != size or 3 * n > 2**31 - 1:
                return None
            verts = np.empty((3 * n, 3), np.float32)
            for s in range(0, n, STL_CHUNK):
                k = min(STL_CHUNK, n - s)
                rec = np.frombuffer(f.read(50 * k), STL_RECORD, count=k)
                verts[3 * s:3 * (s + k)] = rec["v"].reshape(-1, 3)
    except OSError as e:
        raise RtbenchError(f"{label}: cannot be read ({e.strerror})") from None
    except ValueError:  # a short read: the file changed under us; trimesh decides
        return None
    return verts, np.arange(3 * n, dtype=np.int32).reshape(n, 3)


def _short(e: Exception) -> str:
    return str(e).splitlines()[0][:160] if str(e) else type(e).__name__


def save(scene, path) -> Path:
    """Write a Scene as any of SUFFIXES through trimesh (tests and `rtbench` users converting)."""
    import trimesh

    path = Path(path)
    fmt = _format(path)
    mesh = trimesh.Trimesh(np.asarray(scene.vertices, np.float64), np.asarray(scene.faces), process=False)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        mesh.export(str(tmp), file_type=fmt)
        os.replace(tmp, path)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise RtbenchError(f"{path}: cannot be written ({e.strerror})") from None
    return path
