"""The thesis's procedural scenes, ``plane:N`` and ``sphere``, and the floor ``spec+floor`` adds."""

from __future__ import annotations

import math

import numpy as np

from ..errors import RtbenchError
from .scene import Scene

# Albedos: the thesis renders a blue sphere and a purple ("lila") cow.
COLORS = {
    "sphere": (0.20, 0.35, 0.95),
    "cow": (0.62, 0.25, 0.78),
    "plane": (0.85, 0.85, 0.80),
}


def plane_side(n: int) -> int:
    m = math.isqrt(n // 2) if n > 0 else 0
    if n <= 0 or 2 * m * m != n:
        raise RtbenchError(f"plane:{n}: triangle count must be 2*m^2 (8, 32, 128, ... or e.g. 2000000)")
    return m


def plane(n: int) -> Scene:
    """The thesis's square plane (Table A.1), subdivided into n = 2 m^2 triangles, lying in XZ."""
    from ..memory import BVH_BYTES_PER_TRIANGLE, PLANE_BYTES_PER_TRIANGLE, check_host

    m = plane_side(n)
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
