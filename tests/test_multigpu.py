"""The frame split across devices: bands, the device count, and the assembled image equal to the
one-device image byte for byte (faked as N devices on the CPU backends; on real GPUs where
there are any)."""

from __future__ import annotations

import numpy as np
import pytest

from rtbench import tracers
from rtbench import multigpu
from rtbench.core.bvh import build
from rtbench.core.camera import frame
from rtbench.core.errors import RtbenchError

W, H = 96, 72


@pytest.mark.parametrize("height,n", [(1, 1), (72, 1), (72, 2), (72, 3), (100, 7), (1080, 8), (2160, 8), (33, 5)])
def test_bands_cover_the_frame_on_block_rows(height, n):
    bs = multigpu.bands(height, n)
    assert bs[0][0] == 0 and bs[-1][1] == height
    assert all(a[1] == b[0] for a, b in zip(bs, bs[1:]))  # contiguous, disjoint
    assert all(b > a for a, b in bs)  # none empty
    assert all(a % multigpu.ROW_ALIGN == 0 for a, _ in bs)
    assert len(bs) == min(n, -(-height // multigpu.ROW_ALIGN))
    sizes = [b - a for a, b in bs]
    assert max(sizes) - min(sizes) <= 2 * multigpu.ROW_ALIGN  # even, to a block row or two


def test_assign_interleaves():
    assert multigpu.assign([0, 1, 2, 3, 4], 2) == [[0, 2, 4], [1, 3]]
    assert multigpu.assign([0], 3) == [[0], [], []]


def test_parse_gpus():
    assert multigpu.parse_gpus("all", 4) == 4
    assert multigpu.parse_gpus("2", 4) == 2
    for bad, why in [("0", "at least 1"), ("x", "number or 'all'"), ("5", "only 4")]:
        with pytest.raises(RtbenchError, match=why):
            multigpu.parse_gpus(bad, 4)
    with pytest.raises(RtbenchError, match="no CUDA GPU"):
        multigpu.parse_gpus("all", 0)


def test_gpus_refused_for_cpu_backends_and_missing_gpus(cow):
    with pytest.raises(RtbenchError, match="backends that can .*cuda"):
        multigpu.SplitRenderer("numba", cow, 2)
    with pytest.raises(RtbenchError, match="backends that can"):
        multigpu.resolve("embree", "2")
    assert multigpu.resolve("numba", None) == 1
    if multigpu.gpu_count() == 0:
        with pytest.raises(RtbenchError, match="GPU"):
            multigpu.SplitRenderer("cuda", cow, 1)


@pytest.fixture(scope="module")
def cow_bvh(cow):
    return build(cow)


@pytest.fixture(scope="module")
def numba_single(cow, cow_bvh):
    b = tracers.get("numba")
    return b.render(b.prepare(cow, bvh=cow_bvh), frame(cow, W, H), W, H)


@pytest.mark.parametrize("n,per", [(1, 1), (2, 1), (3, 1), (2, 3), (4, 2)])
def test_fake_split_is_byte_identical(cow, cow_bvh, numba_single, n, per):
    with multigpu.SplitRenderer("numba", cow, n, bvh=cow_bvh, fake=True, bands_per_device=per) as r:
        fr = r.render(frame(cow, W, H), W, H)
    assert fr.image.dtype == np.uint8 and fr.image.shape == (H, W, 3)
    assert fr.image.tobytes() == numba_single.image.tobytes()
    assert np.array_equal(fr.heat, numba_single.heat)
    assert fr.counters == numba_single.counters and fr.rays == numba_single.rays
    used = min(n, len(multigpu.bands(H, n * per)))
    assert [d["device"] for d in fr.devices] == list(range(used))
    assert sum(d["rows"] for d in fr.devices) == H
    assert sum(d["rays"] for d in fr.devices) == fr.rays
    t = fr.timings
    assert t["frame_ms"] > 0 and 0 < t["device_frame_ms_max"] <= t["device_frame_ms_sum"]
    assert all(d["frame_ms"] > 0 and d["wall_ms"] > 0 for d in fr.devices)


@pytest.mark.parametrize("concurrent", [False, True])
def test_fake_split_embree(cow, concurrent):
    """Embree is safe in threads: with ``concurrent`` it runs the devices in a thread each, the
    path real GPUs take."""
    ref = tracers.get("embree")
    single = ref.render(ref.prepare(cow), frame(cow, W, H), W, H)
    ref.close()
    with multigpu.SplitRenderer("embree", cow, 3, fake=True, bands_per_device=2, concurrent=concurrent) as r:
        assert (r.pool is not None) == concurrent
        for _ in range(3):
            fr = r.render(frame(cow, W, H), W, H)
            assert fr.image.tobytes() == single.image.tobytes()
    assert fr.heat is None  # embree counts nothing: no heat map to assemble
    assert [d["device"] for d in fr.devices] == [0, 1, 2]


def test_each_device_gets_its_own_scene_copy(cow, cow_bvh):
    with multigpu.SplitRenderer("numba", cow, 2, bvh=cow_bvh, fake=True) as r:
        assert len(r.backends) == len(r.preps) == 2
        assert r.backends[0] is not r.backends[1] and r.preps[0] is not r.preps[1]
        assert len(r.describe()) == 2


def test_speedup():
    assert multigpu.speedup(10.0, 2.5) == 4.0
    assert multigpu.speedup(None, 2.0) is None


@pytest.mark.gpu
@pytest.mark.parametrize("name", multigpu.split_backends())
def test_gpu_split_is_byte_identical(cow, cow_bvh, name):
    why = tracers.availability(name)
    if why is not None:
        pytest.skip(f"{name}: {why}")
    b = tracers.get(name)
    single = b.render(b.prepare(cow, bvh=cow_bvh), frame(cow, W, H), W, H)
    b.close()
    n = multigpu.gpu_count()
    for per in (1, 2):
        with multigpu.SplitRenderer(name, cow, n, bvh=cow_bvh, bands_per_device=per) as r:
            fr = r.render(frame(cow, W, H), W, H)
        assert fr.image.tobytes() == single.image.tobytes()
        assert fr.rays == single.rays


def test_multigpu_run_script_fake_devices(tmp_path, models_dir):
    import importlib.util
    import json
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "multigpu_run.py"
    spec = importlib.util.spec_from_file_location("multigpu_run", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.counts_up_to(8) == [1, 2, 4, 8] and mod.counts_up_to(6) == [1, 2, 4, 6]
    out = tmp_path / "mg.json"
    rc = mod.main(["--fake", "2", "--scenes", "cow", "--resolutions", "64x48", "--configs", "static:1,static:2",
                   "--warmup", "0", "--repeats", "1", "--models", str(models_dir), "--out", str(out)])
    doc = json.loads(out.read_text())
    assert rc == 0 and doc["all_identical"] and doc["fake_devices"]
    split = [r for r in doc["runs"] if r["mode"] == "split"]
    assert [(r["gpus"], r["bands_per_gpu"]) for r in split] == [(1, 1), (1, 2), (2, 1), (2, 2)]
    assert split[0]["speedup"] == 1.0 and all(r["speedup"] > 0 for r in split)
    assert all(len(r["devices"]) == r["gpus"] for r in split)
    assert {"machine", "versions", "git", "start", "end"} <= set(doc)
    assert mod.main(["--fake", "2", "--gpus", "3", "--out", str(tmp_path / "x.json")]) == 2
    assert mod.main(["--fake", "2", "--configs", "even:1", "--out", str(tmp_path / "x.json")]) == 2
    assert not (tmp_path / "x.json").exists()


def test_render_verb_gpus_same_png(monkeypatch, tmp_path, models_dir, capsys):
    """`rtbench render --gpus 2`, with numba standing in for a CUDA backend on 2 fake GPUs."""
    from rtbench import cli

    real = multigpu.SplitRenderer
    monkeypatch.setattr(multigpu, "gpu_count", lambda: 2)
    from rtbench.tracers.numba_cpu import NumbaBackend

    monkeypatch.setattr(NumbaBackend, "split_gpus", True)
    monkeypatch.setattr(multigpu, "SplitRenderer", lambda *a, **k: real(*a, fake=True, **k))
    common = ["--scene", "cow", "--backend", "numba", "--width", "64", "--height", "48", "--models", str(models_dir)]
    assert cli.main(["render", *common, "--gpus", "2", "--bands-per-gpu", "2", "--balance", "adaptive",
                     "--out", str(tmp_path / "a.png")]) == 0
    assert "x2 GPUs" in capsys.readouterr().out
    assert cli.main(["render", *common, "--out", str(tmp_path / "b.png")]) == 0
    assert (tmp_path / "a.png").read_bytes() == (tmp_path / "b.png").read_bytes()
    assert cli.main(["render", *common, "--gpus", "3", "--out", str(tmp_path / "c.png")]) == 2
    assert "only 2 device(s)" in capsys.readouterr().err and not (tmp_path / "c.png").exists()


def test_balanced_bands_follow_the_cost():
    # Last frame: 4 equal bands of 64 rows; the two middle ones (the model) cost 9x the others.
    prev = multigpu.bands(256, 4)
    bs = multigpu.balanced_bands(prev, [1.0, 9.0, 9.0, 1.0], 256, 4)
    sizes = [b - a for a, b in bs]
    assert bs[0][0] == 0 and bs[-1][1] == 256 and all(a % 16 == 0 for a, _ in bs)
    assert sizes[0] > 64 and sizes[3] > 64 and sizes[1] < 64 and sizes[2] < 64  # cheap rows go in bulk
    assert sizes == sizes[::-1]  # symmetric cost, symmetric cuts
    # Uniform cost keeps equal bands; every band keeps at least one block row however skewed.
    assert multigpu.balanced_bands(prev, [1, 1, 1, 1], 256, 4) == prev
    skew = multigpu.balanced_bands(prev, [0.0, 0.0, 0.0, 100.0], 256, 4)
    assert len(skew) == 4 and all(b - a >= 16 for a, b in skew)
    assert multigpu.balanced_bands(prev, [1, 1, 1, 1], 40, 4) == multigpu.bands(40, 4)  # fewer blocks than bands


@pytest.mark.parametrize("per", [1, 2])
def test_adaptive_split_is_byte_identical(cow, cow_bvh, numba_single, per):
    with multigpu.SplitRenderer("numba", cow, 3, bvh=cow_bvh, fake=True, bands_per_device=per,
                                balance="adaptive") as r:
        cuts = []
        for _ in range(3):
            fr = r.render(frame(cow, W, H), W, H)
            assert fr.image.tobytes() == numba_single.image.tobytes()
            assert fr.counters == numba_single.counters
            cuts.append(sorted(tuple(b) for d in fr.devices for b in d["bands"]))
        assert cuts[0] == multigpu.bands(H, 3 * per)  # the first frame has no times yet
        assert all(c[0][0] == 0 and c[-1][1] == H for c in cuts)
    with pytest.raises(RtbenchError, match="unknown balance"):
        multigpu.SplitRenderer("numba", cow, 2, bvh=cow_bvh, fake=True, balance="magic")
