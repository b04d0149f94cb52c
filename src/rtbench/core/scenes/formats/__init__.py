"""Mesh files as validated Scenes: one module a format, named by suffix in READERS.

A format's module has ``read(path, fmt, label, big) -> (vertices, faces)``: ``fmt`` the suffix
without its dot (trimesh's file_type), ``label`` the name errors give the file, ``big`` whether
the file is at least FAST_TEXT_BYTES (where a format has a fast reader, it tries it first).
It raises RtbenchError (one line naming the file) for a file it refuses; load_mesh then passes
the arrays through the validation every scene passes (rtbench.core.scenes.scene.from_arrays:
triangles, finite and in-range vertices, face indices in range, not all degenerate).

- obj: rtbench's own reader (a fast one for big plain files);
- off, ply, stl: fast readers for big plain files (and binary STL at any size), trimesh's reader
  for the rest, with the checks trimesh leaves out (a truncated file is said to be truncated);
- general: trimesh's reader for anything else it reads (glb); gltf: the same, the file checked
  to be JSON first. A file of several meshes is flattened, each node's transform applied.

Every validated file of scene cache MIN_BYTES or more is kept in the scene cache
(rtbench.core.scenes.cache) and read back from there as a memory map the next time.
"""

from __future__ import annotations

import importlib
import os
from pathlib import Path

import numpy as np

from ...errors import RtbenchError
from .. import cache as scene_cache
from ..scene import DEFAULT_COLOR, Scene, check_path, from_arrays

# suffix -> the module here that reads it, imported on first use (fast readers compile numba
# kernels, trimesh is slow to import). A new format: its module and a line here.
READERS = {
    ".obj": "obj",
    ".ply": "ply",
    ".stl": "stl",
    ".glb": "general",
    ".gltf": "gltf",
    ".off": "off",
}
SUFFIXES = tuple(READERS)
FAST_TEXT_BYTES = 1 << 20  # smaller text files (OBJ, OFF, ASCII PLY and STL) take the general path


def is_mesh_path(spec: str) -> bool:
    return spec.lower().endswith(SUFFIXES)


def _format(path: Path) -> str:
    suf = path.suffix.lower()
    if suf not in READERS:
        raise RtbenchError(f"{path}: unsupported mesh format '{path.suffix or '(none)'}'; valid: "
                           + ", ".join(SUFFIXES))
    return suf[1:]


def reader(fmt: str):
    """The module reading format ``fmt`` (a suffix without its dot)."""
    return importlib.import_module(f"{__name__}.{READERS['.' + fmt]}")


def load_mesh(path, name: str | None = None, color=None, cache: bool = True) -> Scene:
    """The validated Scene of a mesh file (any of SUFFIXES), through the scene cache."""
    path = Path(path)
    label = str(path)
    color = tuple(color or DEFAULT_COLOR)
    check_path(path, label)  # a folder, a FIFO (it would block the read), a device: one line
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
    try:
        got = reader(fmt).read(path, fmt, label, size >= FAST_TEXT_BYTES)
    except OSError as e:
        raise RtbenchError(f"{label}: cannot be read ({e.strerror})") from None
    scene = from_arrays(name, got[0], got[1], color, source=label)
    del got  # the reader's arrays (float64 for some) go before the cache entry is written
    if digest is not None:
        scene_cache.store(digest, scene.vertices, scene.faces, label)
    return scene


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
