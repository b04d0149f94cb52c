"""Any mesh file trimesh reads, as a validated Scene: .obj .ply .stl .glb .gltf .off (issue 18).

A file of several meshes (a glTF scene graph, a PLY of parts) is flattened into one triangle list
with each node's transform applied (trimesh's Scene.to_geometry). Every file passes the validation
OBJ files pass (rtbench.core.scenes.from_arrays: triangles, finite and in-range vertices, face
indices in range, not all degenerate), with the same one-line errors naming the file.

Big files: an OBJ of plain ``v``/``f`` lines is read by rtbench.core.fast_obj; every validated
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
FAST_OBJ_BYTES = 1 << 20  # smaller OBJ files take the general path (it is quick there)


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
    from .scenes import DEFAULT_COLOR, Scene, _check_path, from_arrays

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
    if fmt == "obj" and size >= FAST_OBJ_BYTES:
        from . import fast_obj

        try:
            got = fast_obj.read_file(path)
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
    from .scenes import from_arrays, load_obj

    if fmt == "obj":
        return load_obj(path, name=name, color=color)
    v, f = read_trimesh(path, fmt, label)
    return from_arrays(name, v, f, color, source=label)


def read_trimesh(path: Path, fmt: str, label: str):
    """(vertices, faces) of a non-OBJ mesh file through trimesh, flattened, transforms applied."""
    import trimesh

    what = fmt.upper()
    try:
        loaded = trimesh.load(str(path), file_type=fmt, process=False)
    except Exception as e:  # trimesh's readers raise many types on a broken file
        raise RtbenchError(f"{label}: could not be read as {what} ({type(e).__name__}: {_short(e)})") from None
    try:
        if isinstance(loaded, trimesh.Scene):
            if not loaded.geometry:
                raise RtbenchError(f"{label}: no triangles found (the {what} file holds no mesh)")
            meshes = [g for g in loaded.dump() if isinstance(g, trimesh.Trimesh)]  # transforms applied
            if not meshes:
                raise RtbenchError(f"{label}: no triangles found (the {what} file holds no mesh)")
            mesh = meshes[0] if len(meshes) == 1 else trimesh.util.concatenate(meshes)
        else:
            mesh = loaded
        verts = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))))
        faces = np.asarray(getattr(mesh, "faces", np.zeros((0, 3), np.int64)))
    except RtbenchError:
        raise
    except Exception as e:  # noqa: BLE001
        raise RtbenchError(f"{label}: could not be read as {what} ({type(e).__name__}: {_short(e)})") from None
    if faces.size == 0:
        raise RtbenchError(f"{label}: no triangles found (not a mesh, or faces missing)")
    return verts, faces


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
