"""Shared fixtures: every backend under test, the models folder, small helpers.

``backend`` runs a test once per registered backend except the reference (Embree); a backend
that cannot run here (no GPU, no cupy, not written yet) is skipped with its own reason, so the
suite passes on a CPU-only CI machine and covers the GPU backends on the device machine.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

import tracers
from harness.errors import RtbenchError

REFERENCE = "embree"
TESTED = [n for n in tracers.names() if n != REFERENCE]
GPU_HINT = ("cuda", "warp", "optix")

# CI keeps the pinned models beside the clone (../shared/models); use them when nobody said else.
_BESIDE = Path(__file__).resolve().parents[1].parent / "shared" / "models"
if not os.environ.get("RTBENCH_MODELS") and _BESIDE.is_dir():
    os.environ["RTBENCH_MODELS"] = str(_BESIDE)


def _backend_param(name):
    marks = [pytest.mark.gpu] if name.startswith(GPU_HINT) else []
    return pytest.param(name, marks=marks, id=name)


@pytest.fixture(scope="session", params=[_backend_param(n) for n in TESTED])
def backend(request):
    """A live backend instance (one per session), or a skip saying why it can't run here."""
    why = tracers.availability(request.param)
    if why is not None:
        pytest.skip(f"{request.param}: {why}")
    b = tracers.get(request.param)
    yield b
    b.close()


@pytest.fixture(scope="session")
def reference():
    why = tracers.availability(REFERENCE)
    if why is not None:
        pytest.skip(f"{REFERENCE}: {why}")
    b = tracers.get(REFERENCE)
    yield b
    b.close()


@pytest.fixture(scope="session")
def numba_backend():
    return tracers.get("numba")


def need_model(name: str):
    """The scene of a pinned model, or a skip that says how to get it."""
    from harness.scenes import load_scene

    try:
        return load_scene(name)
    except RtbenchError as e:
        pytest.skip(str(e))


@pytest.fixture(scope="session")
def models_dir():
    """The folder holding the pinned models (skips when none is found)."""
    from harness.models import find_model

    try:
        return find_model("cow").parent
    except RtbenchError as e:
        pytest.skip(str(e))


@pytest.fixture(scope="session")
def cow():
    return need_model("cow")


def prepare(backend, scene, builder="binned"):
    """Prepare ``scene`` for any backend; the shared BVH only for those that take one."""
    from harness import bvh

    if backend.name == REFERENCE:
        return backend.prepare(scene)
    return backend.prepare(scene, bvh=bvh.build(scene, builder))


def brute_force(tris: np.ndarray, o: np.ndarray, d: np.ndarray, tmax=None):
    """Closest hits by Moeller-Trumbore over every triangle, in float64 numpy: (t, tri).
    Edges inclusive; t = inf, tri = -1 for a miss."""
    v0 = tris[:, 0].astype(np.float64)
    e1 = tris[:, 1].astype(np.float64) - v0
    e2 = tris[:, 2].astype(np.float64) - v0
    o = o.astype(np.float64)
    d = d.astype(np.float64)
    n = len(o)
    tmax = np.full(n, np.inf) if tmax is None else np.broadcast_to(np.asarray(tmax, np.float64), (n,))
    best_t = np.full(n, np.inf)
    best_k = np.full(n, -1, np.int64)
    for i in range(n):
        q = np.cross(d[i], e2)
        a = np.einsum("ij,ij->i", e1, q)
        with np.errstate(divide="ignore", invalid="ignore"):
            f = 1.0 / a
            s = o[i] - v0
            u = f * np.einsum("ij,ij->i", s, q)
            r = np.cross(s, e1)
            v = f * (r @ d[i])
            t = f * np.einsum("ij,ij->i", e2, r)
        ok = (a != 0) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0) & (t < tmax[i])
        if ok.any():
            k = np.flatnonzero(ok)[np.argmin(t[ok])]
            best_t[i], best_k[i] = t[k], k
    return best_t, best_k
