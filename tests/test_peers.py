"""The peer backends (Warp, OptiX through Mitsuba), the `peers` kind, and the peers/scaling experiments.

Without a GPU the peers run their CPU twins: Warp's CPU device and Mitsuba's ``llvm_ad_rgb``
variant (Embree inside Mitsuba), through the very same code paths as on the GPU, so the
contract and the agreement with Embree are tested everywhere the packages are installed. On a
GPU machine the real backends (registry names "warp", "optix") run in test_tracers.py too.
"""

import numpy as np
import pytest

import test_tracers as tt
from rtbench import tracers
from conftest import need_model, prepare
from rtbench import cells, runner
from rtbench.kinds import peers as peer_kinds
from rtbench.core.camera import frame
from rtbench.core.compare import compare
from rtbench.core.scenes import sphere


def _cpu_twin(name):
    """The CPU variant of a peer, or a skip saying why it cannot run here."""
    if name == "warp":
        mod = pytest.importorskip("warp", reason="needs warp-lang (pip install 'rtbench[warp]')")
        from rtbench.tracers.warp import WarpBackend

        make = lambda: WarpBackend("cpu")  # noqa: E731
        del mod
    else:
        pytest.importorskip("mitsuba", reason="needs mitsuba (pip install 'rtbench[optix]')")
        from rtbench.tracers.optix import OptixBackend

        make = lambda: OptixBackend("llvm_ad_rgb")  # noqa: E731
    try:
        b = make()
        s = sphere()
        b.trace(b.prepare(s), np.array([[0, 0, 5]], np.float32), np.array([[0, 0, -1]], np.float32))
    except Exception as e:  # Warp's CPU compiler or Mitsuba's libLLVM missing
        pytest.skip(f"{name} CPU variant cannot run here: {str(e).splitlines()[0][:120]}")
    return b


@pytest.fixture(scope="module", params=["warp", "optix"])
def twin(request):
    return _cpu_twin(request.param)


@pytest.fixture(scope="module", params=[pytest.param("warp", marks=pytest.mark.gpu),
                                        pytest.param("optix", marks=pytest.mark.gpu)])
def gpu_peer(request):
    why = tracers.availability(request.param)
    if why is not None:
        pytest.skip(f"{request.param}: {why}")
    return tracers.get(request.param)


# --- availability --------------------------------------------------------------------------------

def test_unavailable_says_what_to_install(monkeypatch):
    import rtbench.tracers.optix as to
    import rtbench.tracers.warp as tw

    for n in ("warp", "optix"):  # first: the registry caches what it is told
        why = tracers.availability(n)
        assert why is None or (isinstance(why, str) and why)
    monkeypatch.setattr(tw, "wp", None)
    assert "warp-lang" in tw.unavailable()
    monkeypatch.setattr(to, "mi", None)
    assert "mitsuba" in to.unavailable.__wrapped__()


# --- the CPU twins: the contract and Embree's answers ----------------------------------------------

def test_twin_contract(twin):
    tt.test_hits_contract(twin)
    tt.test_frame_contract(twin)
    tt.test_split_frame_reassembles(twin)
    tt.test_plane_grazing_and_flat_box(twin)


def test_twin_deterministic(twin):
    tt.test_identical_twice(twin, "cow")


@pytest.mark.parametrize("spec", ["sphere", "cow"])
def test_twin_agrees_with_embree(twin, reference, spec):
    scene = need_model(spec) if spec == "cow" else sphere()
    res = compare(twin, reference, scene, 320, 240, repeats=1)
    assert res["passed"], res["failures"]
    assert res["triangle_agreement"] > 0.999


def test_twin_barycentrics_match_embree(twin, reference, cow):
    """u, v in Moeller-Trumbore's convention (u on corner 1, v on corner 2), like Embree's."""
    cam = frame(cow, 160, 120)
    o, d = cam.rays(160, 120)
    a = reference.trace(reference.prepare(cow), o, d)
    b = twin.trace(twin.prepare(cow), o, d)
    same = (a.tri >= 0) & (a.tri == b.tri)
    assert same.sum() > 1000
    assert np.abs(a.u[same] - b.u[same]).max() < 1e-3
    assert np.abs(a.v[same] - b.v[same]).max() < 1e-3


def test_twin_counts_hits_and_shadow_rays(twin, cow):
    w, h = 96, 72
    cam = frame(cow, w, h)
    fr = twin.render(twin.prepare(cow), cam, w, h)
    assert 0 < fr.counters["shadow_rays"] <= fr.counters["hits"] < w * h
    assert fr.rays == w * h + fr.counters["shadow_rays"]
    if tracers.availability("numba") is None:  # the same counts as numba's fused kernel
        nb = tracers.get("numba")
        nf = nb.render(prepare(nb, cow), cam, w, h)
        assert abs(nf.counters["hits"] - fr.counters["hits"]) <= 2
        assert abs(nf.counters["shadow_rays"] - fr.counters["shadow_rays"]) <= 2


# --- the real peers on a GPU -------------------------------------------------------------------------

def test_gpu_peer_agrees_with_embree_on_the_cow(gpu_peer, reference, cow):
    res = compare(gpu_peer, reference, cow, 640, 480, repeats=1)
    print({k: res[k] for k in ("hit_agreement", "triangle_agreement", "t_rel_err_p99", "shadow_agreement",
                               "image_psnr_db")})
    assert res["passed"], res["failures"]


def test_gpu_peer_times_on_the_gpu(gpu_peer, cow):
    w, h = 320, 240
    prep = gpu_peer.prepare(cow)
    cam = frame(cow, w, h)
    fr = gpu_peer.render(prep, cam, w, h)
    o, d = cam.rays(w, h)
    assert 0 < fr.timings["frame_ms"] < fr.timings["end_to_end_ms"] + 1e-3
    assert gpu_peer.trace(prep, o, d).trace_ms > 0
    gpu_peer.occluded(prep, o, d, np.full(len(o), 1e30, np.float32))
    assert gpu_peer.last_occluded_ms > 0
    assert prep.timings["build_ms"] > 0


# --- the peers kind and the two experiments ------------------------------------------------------------

def test_kind_peers_rows(reference, cow, tmp_path):
    cell = cells.Cell("peers", "peers", reference.name, "cow", 64, 48, repeats=2, warmup=1)
    ctx = cells.Context(cell, cow, None, reference, tmp_path)
    out = peer_kinds.kind_peers(ctx)
    rows, summ = out["samples"], out["peers"]
    assert len(rows) == 2 and len(summ) == 1
    r = rows[0]
    assert r["primary_rays"] == 64 * 48 and r["primary_ms"] > 0 and r["frame_ms"] > 0
    assert 0 < r["shadow_only_rays"] <= r["hits"] and r["shadow_timing"] == "wall"
    assert r["build_ms"] >= 0 and r["mem_bytes"] is not None
    s = summ[0]
    assert s["fps"] > 0 and s["primary_rays_per_s"] > 0 and s["shadow_rays_per_s"] > 0


def test_kind_peers_uses_gpu_time_of_occluded(twin, cow, tmp_path):
    """A backend that reports last_occluded_ms gets it as shadow_ms ("gpu" timing)."""
    cell = cells.Cell("scaling", "peers", twin.name, "cow", 48, 32, repeats=1, warmup=0)
    out = peer_kinds.kind_peers(cells.Context(cell, cow, None, twin, tmp_path))
    assert out["samples"][0]["shadow_timing"] == "gpu"
    assert out["scaling"][0]["shadow_rays_per_s"] > 0


def test_experiments_plan():
    cells, notes = runner.plan(["peers"], ["embree", "numba", "cuda", "warp", "optix"])
    assert {c.backend for c in cells} == {"cuda", "warp", "optix"} and {c.kind for c in cells} == {"peers"}
    assert {c.scene for c in cells} == {"sphere", "cow", "stanford-bunny", "plane:2097152"}
    assert {(c.width, c.height) for c in cells} == {(1024, 768), (1920, 1080)}
    cells, notes = runner.plan(["peers"], ["embree", "numba"])
    assert not cells and "peers" in notes[0]
    cells, _ = runner.plan(["scaling"], ["embree", "warp"], quick=True)
    assert {c.backend for c in cells} == {"embree", "warp"}
    full, _ = runner.plan(["scaling"], ["warp"])
    planes = sorted(int(c.scene.split(":")[1]) for c in full if c.scene.startswith("plane:"))
    assert planes[0] == 8 and planes[-1] == 8388608
