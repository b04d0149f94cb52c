"""Generated scene families of any size: ``grid:MODEL:NxM`` and ``soup:N`` (issue 18).

Both are deterministic (the same spec gives the same bytes on every machine: numpy's PCG64
streams, seeded from the spec, and only correctly rounded float operations: + - * / sqrt), and
are built straight into the arrays a Scene holds (float32 vertices, int32 faces), with no
per-triangle temporaries, so 10^8 triangles fit where their arrays fit:

- ``grid:MODEL:NxM``: N x M copies of a pinned model (or ``sphere``), each turned about the
  vertical by its own seeded angle and moved by a small seeded jitter, standing on y = 0 in a
  grid on the XZ plane, flattened into one mesh. Real, detailed surfaces, many of them: the BVH
  grows past the GPU's L2 while each ray's work stays that of one model (it stresses memory).
  ``grid:stanford-bunny:32x32`` is 71,117,824 triangles. Host memory: 12 bytes a vertex plus 12 a
  triangle (the bunny's 0.52 vertices a triangle: about 18 bytes a triangle).
- ``soup:N``: N long, thin, randomly oriented triangles in the box [-1, 1]^3, each a needle of
  length 6 / cbrt(N) (at most 1) and 1/50 as wide: a hairball whose boxes overlap everywhere (the
  worst case for BVH quality; it stresses the builder and incoherent traversal). Unshared
  vertices: 48 bytes a triangle.
"""

from __future__ import annotations

import math
import re
import zlib

import numpy as np

from ..errors import RtbenchError
from .models import MODEL_NAMES
from .scene import Scene

GRID_RE = re.compile(r"grid:([A-Za-z0-9_.-]+):(\d+)x(\d+)")
SOUP_RE = re.compile(r"soup:(\d+)")
PITCH = 2.1  # copy to copy, in units of the model's bounding radius: neighbours never touch
JITTER = 0.15  # largest offset of a copy from its grid point, same units
SOUP_COLOR = (0.78, 0.58, 0.32)
SOUP_CHUNK = 1 << 20  # triangles per generator chunk: bounded temporaries, one seeded stream each
INT32_MAX = 2**31 - 1


def _seed(spec: str) -> int:
    return zlib.crc32(spec.encode())


def parse(spec: str):
    """('grid', model, n, m) or ('soup', n) or None when ``spec`` names no family. A family spec
    with bad numbers is a one-line error (checked without generating anything)."""
    g = GRID_RE.fullmatch(spec)
    if g:
        n, m = int(g.group(2)), int(g.group(3))
        if n < 1 or m < 1:
            raise RtbenchError(f"{spec}: a grid needs at least 1x1 copies")
        if n * m > 1 << 20:
            raise RtbenchError(f"{spec}: at most {1 << 20} copies")
        return ("grid", g.group(1), n, m)
    s = SOUP_RE.fullmatch(spec)
    if s:
        n = int(s.group(1))
        if not 1 <= n <= INT32_MAX // 3:
            raise RtbenchError(f"{spec}: a soup has 1 to {INT32_MAX // 3} triangles (its vertices are int32-indexed)")
        return ("soup", n)
    if spec.startswith(("grid:", "soup:")):
        raise RtbenchError(f"'{spec}' is not a family spec: grid:MODEL:NxM (e.g. grid:stanford-bunny:32x32) or soup:N")
    return None


def host_bytes(n_vertices: int, n_triangles: int) -> int:
    """What a scene's arrays take on the host (float32 xyz, int32 corners)."""
    return 12 * int(n_vertices) + 12 * int(n_triangles)


def _check_fits(spec: str, need: int) -> None:
    from ..camera import host_memory

    have = host_memory()
    if have and need > have:
        raise RtbenchError(f"{spec}: does not fit: its arrays need {need / 2**30:.2f} GiB of host memory, "
                           f"this machine has {have / 2**30:.2f} GiB")


def grid(base, spec: str, n: int, m: int):
    """N x M seeded copies of ``base`` (a Scene) as one Scene named ``spec``."""
    k = n * m
    nv, nf = base.vertices.shape[0], base.faces.shape[0]
    if k * nv > INT32_MAX or k * nf > INT32_MAX:
        raise RtbenchError(f"{spec}: {k * nf} triangles / {k * nv} vertices: more than int32 indices hold")
    _check_fits(spec, host_bytes(k * nv, k * nf))
    # The model centred on its box, radius 1, bottom on y = 0 (float32, as every copy reads it).
    lo, hi = (b.astype(np.float64) for b in base.bounds)
    c = 0.5 * (lo + hi)
    r = max(0.5 * float(np.linalg.norm(hi - lo)), 1e-30)
    v = ((base.vertices.astype(np.float64) - c) / r).astype(np.float32)
    v[:, 1] -= v[:, 1].min()
    x, y, z = (np.ascontiguousarray(v[:, a]) for a in range(3))
    rng = np.random.default_rng(_seed(spec))
    # A rotation about y per copy, as a normalised 2D vector (sqrt and / are correctly rounded,
    # so every machine gets the same bits; cos/sin of libm need not).
    u = rng.standard_normal((k, 2))
    u /= np.sqrt(u[:, 0] ** 2 + u[:, 1] ** 2)[:, None]
    cs, sn = u[:, 0].astype(np.float32), u[:, 1].astype(np.float32)
    jit = rng.uniform(-JITTER, JITTER, (k, 2))
    ii, jj = np.meshgrid(np.arange(n), np.arange(m), indexing="ij")
    tx = ((ii.ravel() - (n - 1) / 2) * PITCH + jit[:, 0]).astype(np.float32)
    tz = ((jj.ravel() - (m - 1) / 2) * PITCH + jit[:, 1]).astype(np.float32)
    verts = np.empty((k * nv, 3), np.float32)
    out = verts.reshape(k, nv, 3)
    tmp = np.empty(nv, np.float32)
    for q in range(k):  # per copy: x' = c x + s z + tx, z' = c z - s x + tz, in this order
        o = out[q]
        np.multiply(x, cs[q], out=o[:, 0])
        np.multiply(z, sn[q], out=tmp)
        o[:, 0] += tmp
        o[:, 0] += tx[q]
        o[:, 1] = y
        np.multiply(z, cs[q], out=o[:, 2])
        np.multiply(x, sn[q], out=tmp)
        o[:, 2] -= tmp
        o[:, 2] += tz[q]
    faces = np.empty((k * nf, 3), np.int32)
    offs = (np.arange(k, dtype=np.int32) * np.int32(nv))[:, None, None]
    np.add(base.faces.astype(np.int32, copy=False)[None], offs, out=faces.reshape(k, nf, 3))
    return Scene(spec, verts, faces, base.color, "procedural")


def soup(spec: str, n: int):
    """N thin needles in [-1, 1]^3 (see the module's text) as one Scene named ``spec``."""
    _check_fits(spec, host_bytes(3 * n, n))
    length = min(1.0, 6.0 / math.cbrt(n))
    width = length / 50.0
    verts = np.empty((3 * n, 3), np.float32)
    tri = verts.reshape(n, 3, 3)
    seed = _seed(spec)
    for ci, s in enumerate(range(0, n, SOUP_CHUNK)):
        e = min(n, s + SOUP_CHUNK)
        rng = np.random.default_rng([seed, ci])  # one stream per chunk: the chunk size fixes the bytes
        p = rng.uniform(-1.0, 1.0, (e - s, 3))
        d = rng.standard_normal((e - s, 3))
        w = rng.standard_normal((e - s, 3))
        d /= np.sqrt((d * d).sum(axis=1))[:, None]
        w -= (w * d).sum(axis=1)[:, None] * d  # the part of w across the needle
        w /= np.sqrt(np.maximum((w * w).sum(axis=1), 1e-300))[:, None]
        d *= 0.5 * length
        tri[s:e, 0] = p - d
        tri[s:e, 1] = p + d
        w *= width
        tri[s:e, 2] = p + w
    faces = np.arange(3 * n, dtype=np.int32).reshape(n, 3)
    return Scene(spec, verts, faces, SOUP_COLOR, "procedural")


def size(spec: str, load) -> tuple[int, int] | None:
    """(vertices, triangles) a family spec will have, without generating it (the base model is
    read for a grid, by ``load``: see generate); None when ``spec`` is no family."""
    p = parse(spec)
    if p is None:
        return None
    if p[0] == "soup":
        return 3 * p[1], p[1]
    base = base_scene(p[1], load)
    return p[2] * p[3] * base.vertices.shape[0], p[2] * p[3] * base.n_triangles


def base_scene(model: str, load):
    if model != "sphere" and model not in MODEL_NAMES:
        raise RtbenchError(f"grid: unknown model '{model}'; valid: sphere, {', '.join(MODEL_NAMES)}")
    return load(model)


def check(spec: str) -> bool:
    """True when ``spec`` is a valid family spec (its model a known name), without loading."""
    p = parse(spec)
    if p is None:
        return False
    if p[0] == "grid" and p[1] != "sphere" and p[1] not in MODEL_NAMES:
        raise RtbenchError(f"{spec}: unknown model '{p[1]}'; valid: sphere, {', '.join(MODEL_NAMES)}")
    return True


def generate(spec: str, load):
    """The Scene a family spec names; ``load(name)`` gives a grid's base model as a Scene
    (the loader passes its load_scene: families sit below it, and it dispatches here)."""
    p = parse(spec)
    if p is None:
        raise RtbenchError(f"'{spec}' is not a family spec")
    if p[0] == "soup":
        return soup(spec, p[1])
    return grid(base_scene(p[1], load), spec, p[2], p[3])
