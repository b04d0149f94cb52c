"""rtbench.race: the ray sets one effects frame makes (kept where made, every bounce of a type in
one set), each backend tracing them in place, and the race's arithmetic. The CPU tests run the
host pipeline (numpy) and Warp's CPU device with numpy arrays standing in for device arrays; the
GPU tests (marked gpu) run the device pipeline (cupy) against the numpy reference and every GPU
backend's trace_device against Embree on the same device sets."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rtbench import race, tracers
from rtbench.core import effects
from rtbench.core.camera import frame
from rtbench.core.compare import _grouped

from conftest import need_model

GLASS = ("reflection,refraction,shadows", "glass,mirror", 1, 4)
AO = ("ao", None, 4, 0)
DIFFUSE = ("diffuse,shadows", None, 2, 0)


def _settings(case):
    eff, mat, spp, depth = case
    return effects.settings(eff, spp=spp, depth=depth, material=mat)


def _live(name):
    why = tracers.availability(name)
    if why is not None:
        pytest.skip(f"{name}: {why}")
    return tracers.get(name)


@pytest.mark.parametrize("case", [GLASS, AO, DIFFUSE], ids=["glass", "ao", "diffuse"])
def test_ray_sets_are_the_recorded_frames(reference, case):
    """ray_sets through the host pipeline = the recorded frame's rays grouped by type (the
    numpy reference of the device pipeline's sets), in RAY_TYPES order, answers included."""
    scene = need_model("cow+floor")
    s = _settings(case)
    prep = reference.prepare(scene)
    cam = frame(scene, 40, 30)
    sets, res = race.ray_sets(effects.HostOps(reference, prep), scene, cam, 40, 30, s)
    ref = effects.render_frame(reference, prep, cam, 40, 30, s, record=True)
    groups = _grouped(ref["records"])
    assert list(sets) == [k for k in effects.RAY_TYPES if k in groups]
    assert np.array_equal(res.image, ref["image"])
    for k, g in groups.items():
        rs = sets[k]
        assert rs.n == len(g["o"]) == ref["rays"][k]
        assert np.array_equal(rs.o, g["o"]) and np.array_equal(rs.d, g["d"])
        assert rs.tmax.dtype == np.float32 and rs.tmax.shape == (rs.n,)
        if rs.any_hit:
            assert np.array_equal(rs.tmax, g["tmax"]) and np.array_equal(rs.occluded, g["occluded"])
        else:
            assert np.isinf(rs.tmax).all() and np.array_equal(rs.tri, g["tri"])
    # from_groups (the effects kind's route: Embree's recorded sets) gives the same sets
    again = race.from_groups(groups)
    assert list(again) == list(sets)
    for k in sets:
        assert np.array_equal(again[k].o, sets[k].o) and np.array_equal(again[k].tmax, sets[k].tmax)


class _HostTracer:
    """A stand-in device tracer over a host backend (numpy arrays for device ones)."""

    name, kind, gpu = "host-stand-in", "cpu", False

    def __init__(self, b):
        self.b = b

    def trace_device(self, prep, o, d, tmax, any_hit, timed_=True):
        if any_hit:
            occ = self.b.occluded(prep, o, d, tmax)
            return None, np.where(occ, 0, -1).astype(np.int32), 1.0
        h = self.b.trace(prep, o, d, None)
        return h.t, h.tri, 2.0

    def occluded_device(self, prep, o, d, tmax, timed_=True):
        return self.b.occluded(prep, o, d, tmax), 1.0


def test_measure_rows_and_arithmetic(reference):
    scene = need_model("cow+floor")
    prep = reference.prepare(scene)
    cam = frame(scene, 32, 24)
    sets, _ = race.ray_sets(effects.HostOps(reference, prep), scene, cam, 32, 24, _settings(GLASS))
    rows = race.measure(_HostTracer(reference), prep, sets, warmup=0, repeats=3)
    assert [r["ray_type"] for r in rows] == [k for k in sets if sets[k].n]
    for r in rows:
        assert r["agreement"] == 1.0 and r["repeats"] == 3 and r["timing"] == "wall"
        ms = 1.0 if sets[r["ray_type"]].any_hit else 2.0
        assert r["gpu_ms"] == ms and r["grays_per_s"] == pytest.approx(r["rays"] / ms / 1e6)
    c = race.combined(rows, ("reflection", "refraction"))
    sel = [r for r in rows if r["ray_type"] in ("reflection", "refraction")]
    assert c["rays"] == sum(r["rays"] for r in sel) and c["gpu_ms"] == pytest.approx(sum(r["gpu_ms"] for r in sel))
    mine = [{**r, "backend": "cuda", "case": "g", "grays_per_s": 4.0} for r in rows]
    peer = [{**r, "backend": "optix", "case": "g", "grays_per_s": 1.0} for r in rows]
    rat = race.ratios(mine + peer)
    assert len(rat) == len(rows) and all(x["ratio"] == 4.0 and x["peer"] == "optix" for x in rat)


def test_version_labels():
    assert race.version_label({"warp": "1.19.0", "bvh_constructor": "sah"}) == "warp 1.19.0 (sah)"
    assert race.version_label({"mitsuba": "3.9.1", "drjit": "1.5.0"}) == "mitsuba 3.9.1, drjit 1.5.0"
    assert race.version_label({}) == ""


def _warp_cpu():
    wp = pytest.importorskip("warp", reason="warp-lang is not installed")
    if not (Path(wp.__file__).parent / "bin" / "warp-clang.so").exists():
        pytest.skip("this warp-lang has no CPU compiler (warp/bin/warp-clang.so)")
    from rtbench.tracers.warp import WarpBackend

    return WarpBackend(device="cpu")


def test_warp_cpu_races_embree_sets(reference):
    """Warp's trace_device / occluded_device (its CPU device, numpy arrays standing in for device
    ones) on every ray type of a glass-on-mirror and an AO frame, against Embree's answers."""
    w = _warp_cpu()
    scene = need_model("cow+floor")
    cam = frame(scene, 40, 30)
    pr, pw = reference.prepare(scene), w.prepare(scene)
    for case in (GLASS, AO):
        sets, _ = race.ray_sets(effects.HostOps(reference, pr), scene, cam, 40, 30, _settings(case))
        for r in race.measure(w, pw, sets, warmup=0, repeats=1):
            assert r["agreement"] >= 0.999, r
            if "t_rel_err_p99" in r:
                assert r["t_rel_err_p99"] < 1e-4, r


@pytest.mark.parametrize("builder", ["sah", "median", "lbvh"])
def test_warp_cpu_builders(builder):
    w = _warp_cpu()
    scene = need_model("cow")
    prep = w.prepare(scene, builder=builder)
    assert prep.bvh_stats["bvh_constructor"] == ("sah" if builder == "lbvh" else builder)  # no CPU LBVH
    cam = frame(scene, 24, 18)
    o, d = cam.rays(24, 18)
    assert (w.trace(prep, o, d).tri >= 0).any()


# ---------------------------------------------------------------- on the GPU

@pytest.mark.gpu
@pytest.mark.parametrize("case", [GLASS, AO, DIFFUSE], ids=["glass", "ao", "diffuse"])
def test_device_sets_equal_numpy_reference(reference, case):
    """The device pipeline's sets (cupy shading and compaction, traced by `cuda`) against the
    host pipeline's (numpy, traced by Embree) on the same frame: the same rays per type, to the
    last bits' rounding where a hit differs (count within 0.5%)."""
    gen = _live("cuda")
    scene = need_model("cow+floor")
    s = _settings(case)
    cam = frame(scene, 64, 48)
    dev, _ = race.device_ray_sets(gen, gen.prepare(scene), cam, 64, 48, s)
    hst, _ = race.ray_sets(effects.HostOps(reference, reference.prepare(scene)), scene, cam, 64, 48, s)
    assert list(dev) == list(hst)
    for k in hst:
        a, b = dev[k], hst[k]
        assert abs(a.n - b.n) <= max(2, 0.005 * b.n), (k, a.n, b.n)
        if a.n == b.n and k == "primary":
            assert np.array_equal(race.host(a.d), b.d)


@pytest.mark.gpu
@pytest.mark.parametrize("name", [n for n in tracers.names() if tracers.declared(n, "device_trace")])
def test_device_trace_agrees_with_embree(reference, name):
    """Every device tracer on the device sets of one glass-on-mirror and one AO frame, in place,
    against Embree's answers to the same rays."""
    b = _live(name)
    gen = _live("cuda")
    scene = need_model("cow+floor")
    cam = frame(scene, 64, 48)
    pb, pr = b.prepare(scene), reference.prepare(scene)
    for case in (GLASS, AO):
        sets, _ = race.device_ray_sets(gen, gen.prepare(scene), cam, 64, 48, _settings(case))
        for k, rs in sets.items():
            ans, ms = race.trace_set(b, pb, rs, True)
            assert ms > 0
            o, d, tm = race.host(rs.o), race.host(rs.d), race.host(rs.tmax)
            if rs.any_hit:
                ref = reference.occluded(pr, o, d, tm)
                assert (race.host(ans) == ref).mean() >= 0.999, (name, k)
            else:
                h = reference.trace(pr, o, d, None)
                t, tri = (race.host(x) for x in ans)
                assert ((tri >= 0) == (h.tri >= 0)).mean() >= 0.999, (name, k)


def test_race_table_and_caveat():
    import pandas as pd

    from rtbench import machine
    from rtbench.kinds.effects import race_table

    base = {"scene": "cow+floor", "width": 64, "height": 48, "case": "ao"}
    rows = [{**base, "backend": "cuda", "ray_type": "ao", "rays": 100, "grays_per_s": 8.0, "gpu_ms": 1.0, "version": "cupy 13"},
            {**base, "backend": "optix", "ray_type": "ao", "rays": 100, "grays_per_s": 2.0, "gpu_ms": 4.0,
             "version": "mitsuba 3.9.1, drjit 1.5.0"},
            {**base, "backend": "warp", "ray_type": "ao", "rays": 100, "grays_per_s": 1.0, "gpu_ms": 8.0,
             "version": "warp 1.19.0 (sah)"},
            {**base, "backend": "cuda", "ray_type": "frame (megakernel)", "rays": 120, "grays_per_s": 20.0, "gpu_ms": 0.5}]
    t = race_table(pd.DataFrame(rows))
    assert list(t.ray_type) == ["ao", "frame (megakernel)"]
    assert "warp 1.19.0 (sah) Grays/s" in t.columns and "optix (mitsuba 3.9.1, drjit 1.5.0) Grays/s" in t.columns
    assert t["cuda/optix"][0] == 4.0 and t["cuda/warp"][0] == 8.0 and np.isnan(t["cuda/optix"][1])
    assert machine.optix_caveat({"gpu": "NVIDIA H100 80GB HBM3", "compute_capability": "9.0"}) == \
        "H100 has no RT cores: OptiX runs its software traversal there"
    assert machine.optix_caveat({"gpu": "NVIDIA GeForce RTX 4090", "compute_capability": "8.9"}) is None
