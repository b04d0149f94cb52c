"""The Scene type (a validated float32 triangle soup with an albedo), from_arrays (the validation
every scene passes) and check_path (what a mesh file's path must be before it is read). The layer
below the rest of rtbench.core.scenes: each part builds its Scenes from here.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import RtbenchError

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
            # max |v| over the vertices is the larger of |lo| and |hi| per axis: exact, from the
            # bounds, no pass over a big scene's vertices (and no temporary of their size)
            far = float(max(np.abs(lo).max(), np.abs(hi).max()))
            self._cache["eps"] = 1e-4 * diag + 2.0 * far * float(np.finfo(np.float32).eps)
        return self._cache["eps"]

    def materialize(self) -> "Scene":
        """The mesh's arrays in the process's own memory, and its bounds taken: a cached scene is
        memory-mapped (rtbench.core.scenes.cache), and reading a mapping the first time costs
        inside whatever is timed next: the first upload of a mapped 71M-triangle scene ran at a
        quarter of the speed of the second, even with every page read in beforehand. One copy
        (page cache to anonymous memory, at memcpy speed) is part of loading; returns self."""
        for name in ("vertices", "faces"):
            a = getattr(self, name)
            if not a.flags.owndata and a.size:  # a mapping (np.memmap) or a view of one
                setattr(self, name, np.array(a, order="C", subok=False))
        self.bounds  # noqa: B018  (cached)
        return self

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
        raise out_of_range(name, "a face", faces, vertices.shape[0])
    if max(float(vertices.max()), -float(vertices.min())) > 1e30:  # |x|, with no copy (all finite here)
        bad = int(np.flatnonzero((np.abs(vertices) > 1e30).any(axis=1))[0])
        raise RtbenchError(f"{name}: vertex {bad + 1} is beyond float32 range (|x| > 1e30)")
    v32 = vertices.astype(np.float32, copy=False)
    for s in range(0, faces.shape[0], 1 << 18):  # in chunks: bounded temporaries for big meshes
        t = v32[faces[s:s + (1 << 18)]].astype(np.float64)
        if (np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1) > 0).any():
            return
    raise RtbenchError(f"{name}: every triangle is degenerate (zero area)")


def out_of_range(name: str, who: str, faces: np.ndarray, nv: int) -> RtbenchError:
    """The error for faces holding an index outside 0..nv-1: the first such index, as held (0-based,
    as every format but OBJ writes it; OBJ's reader names its own, with the line)."""
    bad = faces.flat[int(np.flatnonzero(((faces < 0) | (faces >= nv)).ravel())[0])]
    return RtbenchError(f"{name}: face index out of range ({who} names vertex {int(bad)}; "
                        f"{nv} {'vertex' if nv == 1 else 'vertices'}, counted from 0)")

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


def check_path(path: Path, label: str) -> None:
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
