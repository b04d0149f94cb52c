"""embree's packet path (tracers/embree_lib.py, tracers/embree_packets.py): the library found (also
in a --target install), hits identical to embreex's for every packet width and packing, the fused
frame identical to the host pipeline's and to embreex's, the fallback, and the native reference
(benchmarks/embree_native.c) built, run and tracing the same hits."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import need_model
from rtbench import tracers
from rtbench.core.camera import frame
from rtbench.core.scenes import load_scene, sphere
from rtbench.tracers import embree_lib
from rtbench.tracers.embree import EmbreeBackend, EmbreexBackend

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.skipif(embree_lib.load() is None, reason=f"no packet path here: {embree_lib.why_not()}")


@pytest.fixture(scope="module")
def embreex():
    b = EmbreexBackend()
    yield b
    b.close()


class HostPipeline(EmbreeBackend):
    fused = False


def _rays(scene, w, h):
    cam = frame(scene, w, h)
    return cam, *cam.rays(w, h)


def test_library_found_and_path_said():
    lib = embree_lib.load()
    assert lib.version.startswith("4.") and set(lib.native_widths) <= {4, 8, 16} and lib.native_widths
    b = tracers.get("embree")
    info = b.describe()
    assert info["path"].startswith(f"packets: rtcIntersect{b.K}") and lib.path in info["path"]
    assert tracers.get("embree-embreex").describe()["path"].startswith("embreex")
    assert EmbreeBackend.packets and not EmbreexBackend.packets


def test_lookup_in_a_target_install(tmp_path):
    """pip install --target DIR puts embreex/ and embreex.libs/ side by side in DIR (as the device
    host's wheels are installed): the library is found there, before any other."""
    spec = importlib.util.find_spec("embreex")
    site = Path(next(iter(spec.submodule_search_locations))).parent
    for name in ("embreex", "embreex.libs"):
        (tmp_path / name).symlink_to(site / name, target_is_directory=True)
    code = ("from rtbench.tracers import embree_lib as L; lib = L.load(); "
            "print(L.candidates()[0]); print(lib.path, lib.version)")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")])}
    env.pop(embree_lib.ENV_LIB, None)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    first, loaded = out.stdout.splitlines()
    assert first.startswith(str(tmp_path / "embreex.libs")) and loaded.startswith(first)


def test_fallback_to_embreex_says_why(monkeypatch):
    monkeypatch.setattr(embree_lib, "load", lambda: None)
    monkeypatch.setattr(embree_lib, "why_not", lambda: "libembree4 did not load: test")
    b = EmbreeBackend()
    assert b.lib is None and b.describe()["path"] == "embreex: per-ray calls (libembree4 did not load: test)"
    s = sphere()
    h = b.trace(b.prepare(s), np.array([[0, 0, 5]], np.float32), np.array([[0, 0, -1]], np.float32))
    assert h.tri[0] >= 0
    b.close()


@pytest.mark.parametrize("K", [4, 8, 16])
@pytest.mark.parametrize("spec,w,h", [("sphere", 333, 217), ("cow", 256, 192), ("plane:2048", 64, 48)])
def test_hits_identical_to_embreex(embreex, K, spec, w, h):
    scene = need_model(spec) if spec == "cow" else load_scene(spec)
    cam, o, d = _rays(scene, w, h)
    b = EmbreeBackend(packet_width=K)
    pb, pr = b.prepare(scene), embreex.prepare(scene)
    ref = embreex.trace(pr, o, d)
    for width in (0, w, w + 1):  # K consecutive a packet; the frame's tiles (partial at 333x217); not rows
        got = b.trace(pb, o, d, width=width)
        assert np.array_equal(got.tri, ref.tri) and np.array_equal(got.t, ref.t), width
        hit = ref.tri >= 0  # a miss's u, v: embreex leaves its last hit's, the packet path 0
        assert np.array_equal(got.u[hit], ref.u[hit]) and np.array_equal(got.v[hit], ref.v[hit]), width
        assert not got.u[~hit].any() and not got.v[~hit].any()
    # tmax cuts rays short exactly as embreex's distances do
    tm = np.where(ref.tri >= 0, ref.t * np.float32(0.999), np.float32(5.0)).astype(np.float32)
    got, exp = b.trace(pb, o, d, tm), embreex.trace(pr, o, d, tm)
    assert np.array_equal(got.tri, exp.tri) and np.array_equal(got.t, exp.t)
    tm = np.where(ref.tri >= 0, ref.t * np.float32(1.001), np.float32(5.0)).astype(np.float32)
    occ_b, occ_r = b.occluded(pb, o, d, tm), embreex.occluded(pr, o, d, tm)
    assert np.array_equal(occ_b, occ_r) and occ_b.any() and not occ_b.all()
    b.close()


@pytest.mark.parametrize("spec,w,h", [("sphere", 333, 217), ("cow", 320, 240), ("plane:2048", 64, 48)])
def test_fused_frame_is_the_host_pipelines(embreex, spec, w, h):
    scene = need_model(spec) if spec == "cow" else load_scene(spec)
    cam = frame(scene, w, h)
    b, host = tracers.get("embree"), HostPipeline()
    pb, ph, pr = b.prepare(scene), host.prepare(scene), embreex.prepare(scene)
    fb, fh, fr = b.render(pb, cam, w, h), host.render(ph, cam, w, h), embreex.render(pr, cam, w, h)
    assert np.array_equal(fb.image, fh.image) and np.array_equal(fb.image, fr.image)
    assert fb.rays == fh.rays == fr.rays and fb.counters == fr.counters
    assert fb.timings["frame_ms"] > 0
    for k in (4, 8, 16):  # every packet width's tiles make the same frame
        bk = EmbreeBackend(frame_width=k)
        assert np.array_equal(bk.render(bk.prepare(scene), cam, w, h).image, fb.image), k
    band = b.render(pb, cam, w, h, rows=(h // 3, h // 3 + 7))  # a split frame's band: not whole tiles
    assert np.array_equal(band.image, fb.image[h // 3:h // 3 + 7])
    host.close()


def test_compare_cli_agrees_exactly():
    out = subprocess.run([sys.executable, "-m", "rtbench.cli", "compare", "--backend", "embree", "--reference",
                          "embree-embreex", "--scene", "sphere", "--width", "160", "--height", "120", "--json"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout)
    assert res["hit_agreement"] == 1.0 and res["triangle_agreement"] == 1.0 and res["t_rel_err_max"] == 0
    assert res["shadow_agreement"] == 1.0 and res["image_identical"]


# --- the native reference ------------------------------------------------------------------------

def _bench():
    spec = importlib.util.spec_from_file_location("bench_cpu", ROOT / "benchmarks" / "bench_cpu.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_tile_order_is_the_kernels():
    from rtbench.tracers.embree_packets import TILES

    bench = _bench()
    w, h = 16, 8
    perm = bench.tile_order(w, h, *TILES[16])
    assert sorted(perm.tolist()) == list(range(w * h))
    assert perm[:16].tolist() == [y * w + x for y in range(4) for x in range(4)]  # the first 4x4 tile
    assert perm[16:20].tolist() == [4, 5, 6, 7]  # then the tile to its right


@pytest.mark.skipif(_bench().compiler() is None, reason="no C compiler")
def test_native_reference_traces_the_same_hits(tmp_path):
    from rtbench.tracers.embree_packets import TILES

    bench = _bench()
    exe = bench.build_native(tmp_path)
    scene = need_model("cow")
    w, h = 256, 192
    b = tracers.get("embree")
    p = b.prepare(scene)
    cam, o, d = _rays(scene, w, h)
    hits = b.trace(p, o, d, width=w)
    perm = bench.tile_order(w, h, *TILES[b.K])
    sb = bench.dump_scene(tmp_path / "scene.bin", scene)
    rb = bench.dump_rays(tmp_path / "rays.bin", o[perm], d[perm], 1e37, False)
    res = bench.run_native(exe, b.lib.path, sb, rb, b.K, 2, 0, tmp_path / "hits.bin")
    assert res["rays"] == w * h and res["K"] == b.K and res["rays_per_s_best"] > 0
    t, tri = bench.read_native_hits(tmp_path / "hits.bin", w * h, False)
    assert np.array_equal(tri, hits.tri[perm]) and np.array_equal(t, hits.t[perm])
    assert res["hits"] == int((hits.tri >= 0).sum())
    # shadow rays: occluded
    lit = hits.tri >= 0
    so = o[lit] + d[lit] * hits.t[lit, None] * np.float32(0.5)
    sd = -d[lit]
    st = np.full(len(so), 1e30, np.float32)
    ob = bench.dump_rays(tmp_path / "shadow.bin", so, sd, st, True)
    res = bench.run_native(exe, b.lib.path, sb, ob, b.K, 1, 1, tmp_path / "occ.bin")
    occ = bench.read_native_hits(tmp_path / "occ.bin", len(so), True)
    assert np.array_equal(occ, b.occluded(p, so, sd, st)) and res["query"] == "occluded"


def test_native_reference_refuses_bad_input(tmp_path):
    bench = _bench()
    if bench.compiler() is None:
        pytest.skip("no C compiler")
    exe = bench.build_native(tmp_path)
    (tmp_path / "junk.bin").write_bytes(b"nonsense")
    r = subprocess.run([str(exe), embree_lib.load().path, str(tmp_path / "junk.bin"), str(tmp_path / "junk.bin")],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "not a scene dump" in r.stderr
