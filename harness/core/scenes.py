"""Scenes of the thesis: ``plane:N``, ``sphere``, ``cow``, any pinned model, any OBJ path.

A scene is a validated float32 triangle soup with an albedo. Everything downstream (camera,
BVH, every backend) sees exactly these arrays.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import families, meshfiles
from .errors import RtbenchError
from .models import MODEL_NAMES, find_model

# Albedos: the thesis renders a blue sphere and a purple ("lila") cow.
COLORS = {
    "sphere": (0.20, 0.35, 0.95),
    "cow": (0.62, 0.25, 0.78),
    "plane": (0.85, 0.85, 0.80),
}
DEFAULT_COLOR = (0.80, 0.80, 0.80)


@dataclass
class Scene:
    name: str
    vertices: np.ndarray  # (V, 3) float32
    faces: np.ndarray  # (F, 3) int32
    color: tuple = DEFAULT_COLOR
    source: str = ""
    _tri: np.ndarray | None = field(default=None, repr=False)
    _cache: dict = field(default_factory=dict, repr=False)  # bounds, ray_epsilon: O(V), asked per frame
    floor_start: int | None = None  # `+floor`: triangles from this index on are the floor (with_floor)

    @property
    def n_triangles(self) -> int:
        return int(self.faces.shape[0])

    @property
    def triangles(self) -> np.ndarray:
        """(F, 3, 3) float32 corner positions, the form every backend consumes."""
        if self._tri is None:
            self._tri = np.ascontiguousarray(self.vertices[self.faces], dtype=np.float32)
        return self._tri

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        if "bounds" not in self._cache:
            self._cache["bounds"] = (self.vertices.min(axis=0), self.vertices.max(axis=0))
        return self._cache["bounds"]

    @property
    def ray_epsilon(self) -> float:
        """Shadow-ray offset: scales with the scene's size and its distance from the origin,
        so that neither acne (too small) nor light leaks (too big) appear at any scale.
        The second term is 2 float32 ulps at the farthest vertex: a hit point p = o + t d and
        the offset origin are each rounded (about 0.9 ulp along the normal each), so less gives
        acne far from the origin and more only adds leaks (tests/test_numerics.py measures it)."""
        if "eps" not in self._cache:
            lo, hi = self.bounds
            diag = float(np.linalg.norm(hi.astype(np.float64) - lo))
            far = float(np.abs(self.vertices).max())
            self._cache["eps"] = 1e-4 * diag + 2.0 * far * float(np.finfo(np.float32).eps)
        return self._cache["eps"]

    def transformed(self, scale: float = 1.0, offset=(0.0, 0.0, 0.0)) -> "Scene":
        v = (self.vertices.astype(np.float64) * scale + np.asarray(offset, np.float64)).astype(np.float32)
        return Scene(f"{self.name}*{scale:g}+{tuple(offset)}", v, self.faces, self.color, self.source)


def _check(name: str, vertices: np.ndarray, faces: np.ndarray) -> None:
    """The validation every mesh passes (vertices as given, before the float32 cast); each
    failure names the file and the fault."""
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise RtbenchError(f"{name}: faces are not triangles (shape {faces.shape})")
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise RtbenchError(f"{name}: vertices are not 3D points (shape {vertices.shape})")
    if faces.shape[0] == 0:
        raise RtbenchError(f"{name}: no triangles (is it a mesh file?)")
    if not np.isfinite(vertices).all():
        bad = int(np.flatnonzero(~np.isfinite(vertices).all(axis=1))[0])
        raise RtbenchError(f"{name}: vertex {bad + 1} has a non-finite coordinate (NaN or inf)")
    if faces.min() < 0 or faces.max() >= vertices.shape[0]:
        raise RtbenchError(
            f"{name}: face index out of range (vertices: {vertices.shape[0]}, "
            f"indices {int(faces.min()) + 1}..{int(faces.max()) + 1})"
        )
    if max(float(vertices.max()), -float(vertices.min())) > 1e30:  # |x|, with no copy (all finite here)
        bad = int(np.flatnonzero((np.abs(vertices) > 1e30).any(axis=1))[0])
        raise RtbenchError(f"{name}: vertex {bad + 1} is beyond float32 range (|x| > 1e30)")
    v32 = vertices.astype(np.float32, copy=False)
    for s in range(0, faces.shape[0], 1 << 18):  # in chunks: bounded temporaries for big meshes
        t = v32[faces[s:s + (1 << 18)]].astype(np.float64)
        if (np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1) > 0).any():
            return
    raise RtbenchError(f"{name}: every triangle is degenerate (zero area)")


def from_arrays(name, vertices, faces, color=DEFAULT_COLOR, source="") -> Scene:
    """A validated Scene from arrays; errors name ``source`` (the file) when given."""
    label = source or name
    try:
        v = np.asarray(vertices)
        if v.dtype != np.float32:  # float32 is checked as given: no float64 copy of a big mesh
            v = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise RtbenchError(f"{label}: vertices are not numbers") from None
    f = np.asarray(faces)
    if f.size and not np.issubdtype(f.dtype, np.integer):
        raise RtbenchError(f"{label}: face indices are not integers")
    f = np.ascontiguousarray(f, dtype=np.int32 if f.dtype == np.int32 else np.int64)  # no copy of int32
    _check(label, v, f)
    return Scene(name, np.ascontiguousarray(v, dtype=np.float32), f.astype(np.int32, copy=False), tuple(color), source)


def _read_text(path: Path, label: str) -> str:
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
    """Load an OBJ with rtbench's own reader (rtbench.core.obj: polygons as fans), then validate it."""
    from . import obj

    path = Path(path)
    label = str(path)
    from .memory import OBJ_BYTES_PER_FILE_BYTE, check_host

    _check_path(path, label)
    check_host(label, OBJ_BYTES_PER_FILE_BYTE * path.stat().st_size,
               f" to read (about {OBJ_BYTES_PER_FILE_BYTE} times the file's size)")
    verts, faces = obj.parse(_read_text(path, label), label)
    if faces.size == 0:
        raise RtbenchError(f"{label}: no triangles found (not a mesh, or faces missing)")
    return from_arrays(name or path.stem, verts, faces, color, source=label)


def _check_path(path: Path, label: str) -> None:
    """A regular file (or a link to one); a folder, a FIFO, a device or a missing path is one line
    naming what it is (a FIFO would block the read forever)."""
    import stat

    try:
        mode = path.stat().st_mode
    except FileNotFoundError:
        raise RtbenchError(f"{label}: no such file") from None
    except OSError as e:
        raise RtbenchError(f"{label}: cannot be read ({e.strerror})") from None
    if stat.S_ISDIR(mode):
        raise RtbenchError(f"{label}: is a folder, not a mesh file")
    if not stat.S_ISREG(mode):
        what = "a FIFO (named pipe)" if stat.S_ISFIFO(mode) else "a socket" if stat.S_ISSOCK(mode) else "a device"
        raise RtbenchError(f"{label}: is {what}, not a regular file")


def _short(e: Exception) -> str:
    return str(e).splitlines()[0][:160] if str(e) else type(e).__name__


def _plane_side(n: int) -> int:
    m = math.isqrt(n // 2) if n > 0 else 0
    if n <= 0 or 2 * m * m != n:
        raise RtbenchError(f"plane:{n}: triangle count must be 2*m^2 (8, 32, 128, ... or e.g. 2000000)")
    return m


def plane(n: int) -> Scene:
    """The thesis's square plane (Table A.1), subdivided into n = 2 m^2 triangles, lying in XZ."""
    from .memory import BVH_BYTES_PER_TRIANGLE, PLANE_BYTES_PER_TRIANGLE, check_host

    m = _plane_side(n)
    # the plane, its triangles and the BVH every use of it builds (Embree's or ours), before any of it
    check_host(f"plane:{n}", (PLANE_BYTES_PER_TRIANGLE + BVH_BYTES_PER_TRIANGLE) * n,
               f" for its arrays and a BVH (about {PLANE_BYTES_PER_TRIANGLE + BVH_BYTES_PER_TRIANGLE} bytes a triangle)")
    g = np.linspace(-1.0, 1.0, m + 1, dtype=np.float64)
    xx, zz = np.meshgrid(g, g, indexing="xy")
    verts = np.stack([xx.ravel(), np.zeros(xx.size), zz.ravel()], axis=1)
    i, j = np.meshgrid(np.arange(m), np.arange(m), indexing="xy")
    a = (j * (m + 1) + i).ravel()
    b, c, d = a + 1, a + (m + 1), a + (m + 2)
    # Both triangles wound so that the face normal points up (+y), towards the light.
    faces = np.empty((2 * m * m, 3), np.int64)
    faces[0::2] = np.stack([a, c, b], axis=1)
    faces[1::2] = np.stack([b, c, d], axis=1)
    return Scene(f"plane:{n}", verts.astype(np.float32), faces.astype(np.int32), COLORS["plane"], "procedural")


def sphere(slices: int = 24, stacks: int = 16) -> Scene:
    """A closed UV sphere; 24 x 16 gives the thesis's 720 triangles. Shared vertices, so closed."""
    verts = [(0.0, 1.0, 0.0)]
    for s in range(1, stacks):
        phi = math.pi * s / stacks
        for k in range(slices):
            th = 2 * math.pi * k / slices
            verts.append((math.sin(phi) * math.cos(th), math.cos(phi), math.sin(phi) * math.sin(th)))
    verts.append((0.0, -1.0, 0.0))
    south = len(verts) - 1
    faces = []
    ring = lambda s, k: 1 + (s - 1) * slices + (k % slices)  # noqa: E731
    for k in range(slices):
        faces.append((0, ring(1, k + 1), ring(1, k)))
    for s in range(1, stacks - 1):
        for k in range(slices):
            a, b = ring(s, k), ring(s, k + 1)
            c, d = ring(s + 1, k), ring(s + 1, k + 1)
            faces.append((a, b, c))
            faces.append((b, d, c))
    for k in range(slices):
        faces.append((south, ring(stacks - 1, k), ring(stacks - 1, k + 1)))
    return Scene("sphere", np.array(verts, np.float32), np.array(faces, np.int32), COLORS["sphere"], "procedural")


SCENE_HELP = ("plane:N (N = 2*m^2), sphere, " + ", ".join(MODEL_NAMES) + ", grid:MODEL:NxM, soup:N, "
              "or a path to a mesh file (.obj .ply .stl .glb .gltf .off) (any + '+floor')")


FLOOR_SUFFIX = "+floor"
FLOOR_COLOR = (0.55, 0.55, 0.52)


def with_floor(scene: Scene) -> Scene:
    """``spec+floor``: the scene with a square floor (two triangles, facing up) just under its
    bounds, twice its largest horizontal extent on a side, centred under it; the floor's
    triangles come last (Scene.floor_start), so the model's triangle ids are unchanged."""
    lo, hi = (b.astype(np.float64) for b in scene.bounds)
    c = 0.5 * (lo + hi)
    diag = float(np.linalg.norm(hi - lo))
    half = max(hi[0] - lo[0], hi[2] - lo[2], 1e-30)
    y = lo[1] - 1e-3 * diag  # a hair below, so a flat-bottomed model does not share its plane
    quad = np.array([[c[0] - half, y, c[2] - half], [c[0] + half, y, c[2] - half],
                     [c[0] + half, y, c[2] + half], [c[0] - half, y, c[2] + half]], np.float32)
    n = len(scene.vertices)
    faces = np.array([[n, n + 3, n + 1], [n + 1, n + 3, n + 2]], np.int32)  # normals +y
    return Scene(scene.name + FLOOR_SUFFIX, np.concatenate([scene.vertices, quad]),
                 np.concatenate([scene.faces, faces]), scene.color, scene.source, floor_start=scene.n_triangles)


def scene_kind(spec: str) -> str:
    """What a scene spec names, without loading it: 'plane', 'sphere', 'model' or 'file'; an
    unknown spec or a bad plane size is a one-line error (an experiment file is checked with it
    before anything runs). ``spec+floor`` is the kind of ``spec``."""
    spec = spec.strip()
    if spec.endswith(FLOOR_SUFFIX) and spec != FLOOR_SUFFIX:
        return scene_kind(spec[:-len(FLOOR_SUFFIX)])
    m = re.fullmatch(r"plane:(\d+)", spec)
    if m:
        _plane_side(int(m.group(1)))
        return "plane"
    if spec == "sphere":
        return "sphere"
    if spec in MODEL_NAMES:
        return "model"
    if families.check(spec):  # grid:MODEL:NxM, soup:N (a bad one is its own error)
        return "family"
    if meshfiles.is_mesh_path(spec) or os.sep in spec:
        return "file"
    raise RtbenchError(f"unknown scene '{spec}'; valid: {SCENE_HELP}")


def load_scene(spec: str, models_dir=None) -> Scene:
    """Resolve a scene name (as the CLI and experiment files write it) to a Scene."""
    spec = spec.strip()
    kind = scene_kind(spec)
    if spec.endswith(FLOOR_SUFFIX):
        return with_floor(load_scene(spec[:-len(FLOOR_SUFFIX)], models_dir))
    if kind == "plane":
        return plane(int(spec.split(":", 1)[1]))
    if kind == "sphere":
        return sphere()
    if kind == "family":
        return families.generate(spec, models_dir)
    if kind == "model":
        return meshfiles.load_mesh(find_model(spec, models_dir), name=spec, color=COLORS.get(spec, DEFAULT_COLOR))
    return meshfiles.load_mesh(spec)
