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

from rtbench import tracers
from rtbench.core.errors import RtbenchError

REFERENCE = tracers.REFERENCE
TESTED = [n for n in tracers.names() if n != REFERENCE]

# CI keeps the pinned models beside the clone (../shared/models); use them when nobody said else.
_BESIDE = Path(__file__).resolve().parents[1].parent / "shared" / "models"
if not os.environ.get("RTBENCH_MODELS") and _BESIDE.is_dir():
    os.environ["RTBENCH_MODELS"] = str(_BESIDE)


def _backend_param(name):
    marks = [pytest.mark.gpu] if tracers.declared(name, "kind") == "gpu" else []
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
    from rtbench.core.scenes import load_scene

    try:
        return load_scene(name)
    except RtbenchError as e:
        pytest.skip(str(e))


@pytest.fixture(scope="session")
def models_dir():
    """The folder holding the pinned models (skips when none is found)."""
    from rtbench.core.scenes.models import find_model

    try:
        return find_model("cow").parent
    except RtbenchError as e:
        pytest.skip(str(e))


@pytest.fixture(scope="session")
def cow():
    return need_model("cow")


def prepare(backend, scene, builder="binned"):
    """Prepare ``scene`` for any backend; the shared BVH only for those that take one."""
    from rtbench.core import bvh

    if backend.own_bvh:
        return backend.prepare(scene)
    return backend.prepare(scene, bvh=bvh.build(scene, builder))


def robust_brute_force(tris, o, d):
    """Per ray, in float64: the triangles it surely hits (t, well inside, well conditioned) and
    those it may hit within rounding (near an edge, grazing, degenerate)."""
    v0 = tris[:, 0].astype(np.float64)
    e1 = tris[:, 1] - v0
    e2 = tris[:, 2] - v0
    out = []
    for i in range(len(o)):
        oi, di = o[i].astype(np.float64), d[i].astype(np.float64)
        q = np.cross(di, e2)
        a = np.einsum("ij,ij->i", e1, q)
        scale = np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1)
        well = (np.abs(a) > 1e-2 * scale) & (scale > 1e-4)
        with np.errstate(all="ignore"):
            f = 1.0 / a
            s = oi - v0
            u = f * np.einsum("ij,ij->i", s, q)
            r = np.cross(s, e1)
            v = f * (r @ di)
            t = f * np.einsum("ij,ij->i", e2, r)
            m = np.minimum(np.minimum(u, v), 1 - u - v)
            tol = 1e-3
            sure = well & (m > tol) & (t > tol)
            maybe = ~well | ((m > -tol) & (t > -tol))
        out.append((t, sure, maybe, well))
    return out


def check_against_brute(hits, tris, o, d):
    for i, (t, sure, maybe, well) in enumerate(robust_brute_force(tris, o, d)):
        k, th = int(hits.tri[i]), float(hits.t[i])
        if k < 0:
            assert not sure.any(), f"ray {i} missed triangle {np.flatnonzero(sure)} (t={t[sure]})"
            continue
        assert maybe[k], f"ray {i} hit triangle {k} that it passes by"
        if well[k]:
            assert th == pytest.approx(t[k], rel=1e-4, abs=1e-4)
        if sure.any():
            assert th <= t[sure].min() + 1e-3, f"ray {i}: t {th} beyond the closest sure hit {t[sure].min()}"


@pytest.fixture
def fresh(monkeypatch, tmp_path):
    """rtbench.core.compiling as in a new process, its recorded figures in tmp_path's own cache."""
    from rtbench.core import compiling

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.setattr(compiling, "_state", compiling.fresh_state(installed=True))
    monkeypatch.setattr(compiling, "notify", None)
    return tmp_path
