"""Watertightness, measured: rays aimed exactly at a mesh's shared edges and vertices.

Used by tests/test_numerics.py (leaks must be zero for rtbench's own tracers) and by the
embree-regression experiment (a leak column for every backend, peers included).
"""

from __future__ import annotations

import numpy as np


def edge_and_vertex_rays(scene, seed: int = 1, per_edge: int = 4):
    """Rays aimed exactly at points of shared edges (midpoints and random points) and at every
    vertex, each from outside the surface along a jittered vertex normal, at half the scene's
    size: (origins, directions) as float32, the distance to the aimed point, and ``through``.

    The segment ends on the surface, so the closest hit can't be farther than its end: a ray
    that gets farther (or misses) slipped through a crack between two triangles. ``through``
    marks the rays that must hit: the aimed edge has exactly two triangles (a vertex: some
    triangle uses it, and only such edges meet there) and every triangle there faces the ray the
    same way. A ray aimed at a silhouette only touches the surface, and its float32 version may
    pass just outside: a miss that is right; at a boundary edge there is no second triangle to catch it."""
    rng = np.random.default_rng(seed)
    v = scene.vertices.astype(np.float64)
    f = scene.faces.astype(np.int64)
    t = v[f]
    fn = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    norm = np.linalg.norm(fn, axis=1)
    fn = np.divide(fn, norm[:, None], out=np.zeros_like(fn), where=norm[:, None] > 0)  # degenerate: 0
    vn = np.zeros_like(v)
    for k in range(3):
        np.add.at(vn, f[:, k], fn)
    e, eid = np.unique(np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1), axis=0,
                       return_inverse=True)
    eid = eid.ravel()
    eface = np.repeat(np.arange(len(f))[None], 3, axis=0).ravel()  # the face of each entry, in eid's order
    two = np.bincount(eid, minlength=len(e)) == 2
    vert_ok = np.bincount(f.ravel(), minlength=len(v)) > 0  # an OBJ may list vertices no face uses
    vert_ok[e[~two].ravel()] = False
    fr = np.concatenate([[0.5], rng.uniform(0.02, 0.98, per_edge - 1)])
    P = np.concatenate([v[e[:, 0]] * (1 - a) + v[e[:, 1]] * a for a in fr] + [v])
    N = np.concatenate([vn[e[:, 0]] + vn[e[:, 1]]] * len(fr) + [vn])
    N /= np.maximum(np.linalg.norm(N, axis=1)[:, None], 1e-30)
    lo, hi = scene.bounds
    R = 0.5 * float(np.linalg.norm(hi.astype(np.float64) - lo))
    out = N + 0.4 * rng.normal(size=N.shape)
    out /= np.linalg.norm(out, axis=1)[:, None]
    o = P + R * out
    d = P - o
    dist = np.linalg.norm(d, axis=1)
    o32, d32 = o.astype(np.float32), (d / dist[:, None]).astype(np.float32)
    # facing of every triangle at the aimed edge (per edge ray) or vertex (per vertex ray)
    facing = np.zeros((len(o), 3))  # counts of dot(n, d) < 0, == 0, > 0
    dd = d32.astype(np.float64)
    entries = [(r * len(e) + eid, eface) for r in range(len(fr))]
    entries += [(len(fr) * len(e) + f[:, k], np.arange(len(f))) for k in range(3)]
    for ray, face in entries:
        np.add.at(facing, (ray, 1 + np.sign(np.einsum("ij,ij->i", fn[face], dd[ray])).astype(int)), 1)
    manifold = np.concatenate([np.tile(two, len(fr)), vert_ok])
    through = manifold & (facing[:, 1] == 0) & ((facing[:, 0] == 0) | (facing[:, 2] == 0))
    return o32, d32, dist, through


def leaks(backend, prep, scene) -> tuple[int, int]:
    """(leaked, rays): of the rays that must hit (``through``), those that got past the surface."""
    o, d, dist, through = edge_and_vertex_rays(scene)
    h = backend.trace(prep, o, d)
    leaked = ~(h.t <= dist * (1 + 1e-3)) & through  # a miss (inf) leaks too
    return int(leaked.sum()), int(through.sum())
