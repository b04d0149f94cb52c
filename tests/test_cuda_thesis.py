"""cuda-thesis on the GPU: rays bit-identical to the CPU's, agreement with Embree and numba on the
thesis's scenes, split frames, block sizes, counters, large scenes, out-of-memory errors.
Without cupy or a GPU these skip with the reason; the availability test runs instead."""

from __future__ import annotations

import numpy as np
import pytest

import tracers
from harness import bvh as bvhmod
from harness import compare, shading
from harness.camera import frame
from harness.errors import RtbenchError
from harness.scenes import load_scene

from conftest import need_model

NAME = "cuda-thesis"
WHY = tracers.availability(NAME)


def needs_gpu(f):
    """The gpu mark, and a skip that says why where cuda-thesis can't run."""
    return pytest.mark.gpu(pytest.mark.skipif(WHY is not None, reason=f"{NAME} unavailable: {WHY}")(f))


SCENES = ("sphere", "cow", "stanford-bunny", "plane:32768")
RESOLUTIONS = ((640, 480), (1920, 1080))


def _scene(spec):
    return need_model(spec) if spec in ("cow", "stanford-bunny") else load_scene(spec)


_cache: dict = {}


def _prepared(b, spec):
    """(scene, bvh, prepared on cuda-thesis), built once per scene for the whole module."""
    if spec not in _cache:
        s = _scene(spec)
        h = bvhmod.build(s)
        _cache[spec] = (s, h, b.prepare(s, bvh=h))
    return _cache[spec]


@pytest.fixture(scope="module")
def thesis():
    if WHY is not None:
        pytest.skip(f"{NAME} unavailable: {WHY}")
    return tracers.get(NAME)


def test_unavailable_says_why():
    """Where it cannot run, the registry gives a reason and get() a one-line RtbenchError."""
    if WHY is None:
        pytest.skip(f"{NAME} is available here")
    assert isinstance(WHY, str) and WHY
    with pytest.raises(RtbenchError, match="unavailable"):
        tracers.get(NAME)


def test_source_inlines_common_header():
    from tracers.cuda import source

    src = source("thesis.cu")
    assert "struct CameraParams" in src and '#include "common.cuh"' not in src
    assert '#line 1 "common.cuh"' in src


@needs_gpu
@pytest.mark.parametrize("w,h", [(640, 480), (333, 197)])
def test_rays_bit_identical(thesis, w, h):
    cam = frame(load_scene("sphere"), w, h)
    o, d = cam.rays(w, h)
    go, gd = thesis.rays_gpu(cam, w, h)
    assert np.array_equal(go.view(np.uint32), o.view(np.uint32))
    assert np.array_equal(gd.view(np.uint32), d.view(np.uint32))
    # a band of rows: the same rays as in the full frame
    _, bd = thesis.rays_gpu(cam, w, h, rows=(5, 17))
    assert np.array_equal(bd.view(np.uint32), d[5 * w:17 * w].view(np.uint32))


@needs_gpu
@pytest.mark.parametrize("w,h", RESOLUTIONS, ids=[f"{w}x{h}" for w, h in RESOLUTIONS])
@pytest.mark.parametrize("spec", SCENES)
def test_agrees_with_embree_and_numba(thesis, reference, numba_backend, spec, w, h):
    s, h_bvh, prep = _prepared(thesis, spec)
    res = compare.compare(thesis, reference, s, w, h, bvh=h_bvh, repeats=1)
    assert res["failures"] == [], res
    cam = frame(s, w, h)
    fn = numba_backend.render(numba_backend.prepare(s, bvh=h_bvh), cam, w, h)
    fg = thesis.render(prep, cam, w, h)
    assert shading.psnr(fn.image, fg.image) >= compare.PSNR_MIN_DB
    assert fg.image.shape == (h, w, 3) and fg.image.dtype == np.uint8
    assert fg.counters["hits"] == pytest.approx(fn.counters["hits"], rel=1e-3, abs=20)
    assert fg.counters["shadow_rays"] == pytest.approx(fn.counters["shadow_rays"], rel=1e-3, abs=20)
    assert fg.rays == w * h + fg.counters["shadow_rays"]
    # same BVH, same traversal order: the work counted matches numba's closely
    for k in ("nodes_visited", "tris_tested"):
        assert fg.counters[k] == pytest.approx(fn.counters[k], rel=0.1), k
    assert fg.heat.shape == (h, w) and int(fg.heat.sum()) == fg.counters["nodes_visited"] + fg.counters["tris_tested"]
    for k in ("frame_ms", "download_ms", "end_to_end_ms"):
        assert fg.timings[k] > 0
    assert fg.timings["end_to_end_ms"] >= fg.timings["frame_ms"]


@needs_gpu
def test_trace_counters_and_misses(thesis):
    s, h_bvh, prep = _prepared(thesis, "sphere")
    cam = frame(s, 64, 48)
    o, d = cam.rays(64, 48)
    hits = thesis.trace(prep, o, d)
    assert hits.t.dtype == np.float32 and hits.tri.dtype == np.int32
    miss = hits.tri < 0
    assert miss.any() and (~miss).any()
    assert np.isinf(hits.t[miss]).all() and np.isfinite(hits.t[~miss]).all()
    assert (hits.nodes_visited >= 1).all() and (hits.tris_tested[~miss] >= 1).all()
    assert hits.trace_ms > 0
    # tmax shorter than every hit: nothing is hit, nothing occludes
    short = np.full(len(o), 1e-6, np.float32)
    assert (thesis.trace(prep, o, d, short).tri < 0).all()
    assert not thesis.occluded(prep, o, d, short).any()
    assert (thesis.occluded(prep, o, d, np.full(len(o), np.inf, np.float32)) == ~miss).all()
    assert len(thesis.trace(prep, o[:0], d[:0]).t) == 0


@needs_gpu
def test_rows_reassemble_byte_identical(thesis):
    s, _, prep = _prepared(thesis, "cow")
    w, h = 640, 480
    cam = frame(s, w, h)
    full = thesis.render(prep, cam, w, h)
    cuts = (0, 1, 100, 231, 479, 480)  # not multiples of the block, one single-row band
    parts = [thesis.render(prep, cam, w, h, rows=(a, b)) for a, b in zip(cuts, cuts[1:])]
    assert np.array_equal(np.concatenate([p.image for p in parts]), full.image)
    assert np.array_equal(np.concatenate([p.heat for p in parts]), full.heat)
    for k in ("hits", "shadow_rays", "nodes_visited", "tris_tested"):
        assert sum(p.counters[k] for p in parts) == full.counters[k]
    with pytest.raises(RtbenchError):
        thesis.render(prep, cam, w, h, rows=(10, 10))
    with pytest.raises(RtbenchError):
        thesis.render(prep, cam, w, h, rows=(0, 481))


@needs_gpu
def test_block_size_does_not_change_the_image(thesis):
    s, _, prep = _prepared(thesis, "sphere")
    cam = frame(s, 320, 240)
    ref = thesis.render(prep, cam, 320, 240).image
    b = tracers.get(NAME)
    for block in ((8, 8), (32, 8), (7, 13), (1, 1), (32, 32)):
        b.block = block
        assert np.array_equal(b.render(prep, cam, 320, 240).image, ref), block
    for bad in ((0, 16), (64, 32), ("a", 1)):
        b.block = bad
        with pytest.raises(RtbenchError):
            b.render(prep, cam, 320, 240)


@needs_gpu
def test_count_off_skips_the_counting_launch(thesis):
    s, _, prep = _prepared(thesis, "sphere")
    b = tracers.get(NAME)
    b.count = False
    cam = frame(s, 160, 120)
    f = b.render(prep, cam, 160, 120)
    assert f.heat is None and "nodes_visited" not in f.counters and f.counters["hits"] > 0
    assert np.array_equal(f.image, thesis.render(prep, cam, 160, 120).image)


@needs_gpu
@pytest.mark.slow
def test_large_plane_and_bunny(thesis, numba_backend):
    """The thesis's upload failed above 100k triangles; 8M must work, and match numba."""
    for spec in ("plane:8000000", "stanford-bunny"):
        s = _scene(spec)
        h_bvh = bvhmod.build(s)
        prep = thesis.prepare(s, bvh=h_bvh)
        assert prep.timings["upload_ms"] > 0 and prep.timings["build_ms"] > 0
        cam = frame(s, 640, 480)
        f = thesis.render(prep, cam, 640, 480)
        fn = numba_backend.render(numba_backend.prepare(s, bvh=h_bvh), cam, 640, 480)
        assert f.counters["hits"] > 0
        assert shading.psnr(fn.image, f.image) >= compare.PSNR_MIN_DB
        del prep


@needs_gpu
def test_out_of_memory_is_a_clear_error(thesis):
    import cupy

    from tracers.cuda import alloc

    with pytest.raises(RtbenchError, match=r"GPU out of memory allocating .*MiB free"):
        alloc((1 << 46,), np.uint8, "an absurd buffer")
    # a scene that does not fit (the pool capped at 1 MiB) fails in prepare, with the numbers
    pool = cupy.get_default_memory_pool()
    s, h_bvh, _ = _prepared(thesis, "plane:32768")
    pool.free_all_blocks()
    pool.set_limit(size=1 << 20)
    try:
        with pytest.raises(RtbenchError, match=r"GPU out of memory uploading the scene's"):
            thesis.prepare(s, bvh=h_bvh)
    finally:
        pool.set_limit(size=0)

