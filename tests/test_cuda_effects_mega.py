"""The `cuda` backend's effects megakernel (tracers/cuda/effects_mega.cu, .py).

On the CPU (everywhere g++ is): effects_mega.cu compiled with g++ over test_cuda_fast's shim of
the CUDA built-ins, its per-pixel function fx_pixel run over a small frame, against
rtbench.core.effects' host pipeline traced by the same traversal (traverse.cuh, compiled into the
same program): the same rays by type, exactly, and the image to float rounding (the megakernel
sums a pixel's contributions depth first, the reference level by level). On the GPU (marked
gpu): the megakernel against the wavefront on the device and against Embree."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest

from rtbench import tracers
from rtbench.core import bvh as bvhmod
from rtbench.core import effects
from rtbench.core.camera import frame
from rtbench.core.errors import RtbenchError
from rtbench.core.shading import psnr
from rtbench.tracers.base import Hits
from rtbench.tracers.cuda import effects_mega, fast

from conftest import need_model
from test_cuda_fast import GXX, SHIM, SLURP_FN, host_layouts

CASES = [("ao", 4, 0, None), ("soft-shadows", 4, 0, None), ("diffuse,shadows", 4, 0, None),
         ("diffuse", 3, 0, None), ("reflection,refraction,shadows", 1, 4, "glass,mirror"),
         ("reflection,shadows", 1, 3, None),
         (",".join(e for e in effects.EFFECTS if e != "shadows"), 2, 4, None)]  # every effect (a new one too)

DRIVER = '#include "effects_mega.cu"\n' + SLURP_FN + r"""
int main(int argc, char** argv) {
    std::vector<char> nodes = slurp(argv[2]), tris = slurp(argv[3]);
    const Node4* N = (const Node4*)nodes.data();
    const float4* T = (const float4*)tris.data();
    if (argv[1][0] == 'r') {  // rays nodes tris rays(o, d, tmax) any out: t..., tri id...
        std::vector<char> rays = slurp(argv[4]);
        int any = atoi(argv[5]);
        const float* R = (const float*)rays.data();
        int n = (int)(rays.size() / 28);
        std::vector<float> t(n);
        std::vector<int> k(n);
        for (int i = 0; i < n; ++i) {
            int nv = 0, nt = 0;
            Ray r = make(make_float3(R[7 * i], R[7 * i + 1], R[7 * i + 2]), make_float3(R[7 * i + 3], R[7 * i + 4], R[7 * i + 5]));
            Hit h = any ? traverse<true>(N, T, r, R[7 * i + 6], nv, nt) : traverse<false>(N, T, r, R[7 * i + 6], nv, nt);
            t[i] = h.t;
            k[i] = h.k >= 0 ? tri_id(T, h.k) : -1;
        }
        FILE* f = fopen(argv[6], "wb");
        fwrite(t.data(), 4, n, f);
        fwrite(k.data(), 4, n, f);
        fclose(f);
        return 0;
    }
    // frame nodes tris params mat alb cn flags spp depth seed w h out: rgb bytes, then 7 counts
    std::vector<char> params = slurp(argv[4]), mat = slurp(argv[5]), alb = slurp(argv[6]), cn = slurp(argv[7]);
    int flags = atoi(argv[8]), spp = atoi(argv[9]), depth = atoi(argv[10]);
    unsigned seed = (unsigned)strtoul(argv[11], 0, 10);
    int w = atoi(argv[12]), h = atoi(argv[13]);
    const FxParams fp = *(const FxParams*)params.data();
    Scene sc;
    sc.nodes = N; sc.tris = T; sc.mat = (const int*)mat.data(); sc.alb = (const float*)alb.data();
    sc.cn = (const float*)cn.data();
    std::vector<unsigned char> img(3 * w * h);
    unsigned cnt[N_RAY_TYPES] = {0, 0, 0, 0, 0, 0, 0};
    for (int y = 0; y < h; ++y)
        for (int x = 0; x < w; ++x) {
            float3 c = fx_pixel(sc, fp, flags, spp, depth, seed, x, y, w, h, cnt);
            unsigned char* q = img.data() + 3 * (y * w + x);
            q[0] = fx_u8(c.x); q[1] = fx_u8(c.y); q[2] = fx_u8(c.z);
        }
    FILE* f = fopen(argv[14], "wb");
    fwrite(img.data(), 1, img.size(), f);
    fwrite(cnt, 4, N_RAY_TYPES, f);
    fclose(f);
    return 0;
}
"""

EXTRA_SHIM = r"""
static inline unsigned __shfl_xor_sync(unsigned, unsigned v, int) { return 0u; }  // one lane a warp
"""


class HostMega:
    """effects_mega.cu on the CPU: its traversal as a backend (trace, occluded) for the host
    pipeline, and its frame (fx_pixel over every pixel)."""

    name, kind = "cuda-mega-host", "cpu"
    own_bvh = False

    def __init__(self, tmp):
        from pathlib import Path

        self.dir = tmp
        (tmp / "shim.h").write_text(SHIM + EXTRA_SHIM, encoding="utf-8")
        (tmp / "drv.cpp").write_text(DRIVER, encoding="utf-8")
        self.exe = tmp / "drv"
        from rtbench.tracers.cuda import defines

        r = subprocess.run([GXX, "-std=c++17", "-O1", "-ffp-contract=off", "-w", *defines("effects_mega.cu"),
                            "-I", str(Path(fast.__file__).parent),
                            "-include", str(tmp / "shim.h"), "-o", str(self.exe), str(tmp / "drv.cpp")],
                           capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr[-3000:]

    def prepare(self, scene, bvh=None, builder="binned"):
        nodes, tris = host_layouts(scene, bvh or bvhmod.build(scene))
        (self.dir / "nodes.bin").write_bytes(nodes)
        (self.dir / "tris.bin").write_bytes(tris)
        from types import SimpleNamespace

        return SimpleNamespace(scene=scene)

    def _rays(self, o, d, tmax, any_hit):
        n = len(o)
        tm = np.full(n, np.inf, np.float32) if tmax is None else np.broadcast_to(np.float32(tmax), (n,))
        rays = np.concatenate([np.float32(o).reshape(n, 3), np.float32(d).reshape(n, 3), np.float32(tm)[:, None]], 1)
        (self.dir / "rays.bin").write_bytes(np.ascontiguousarray(rays, np.float32).tobytes())
        subprocess.run([str(self.exe), "rays", str(self.dir / "nodes.bin"), str(self.dir / "tris.bin"),
                        str(self.dir / "rays.bin"), str(int(any_hit)), str(self.dir / "out.bin")], check=True,
                       timeout=300)
        raw = (self.dir / "out.bin").read_bytes()
        return np.frombuffer(raw[:4 * n], np.float32).copy(), np.frombuffer(raw[4 * n:], np.int32).copy()

    def trace(self, prep, o, d, tmax=None):
        t, tri = self._rays(o, d, tmax, False)
        return Hits(t, tri, t, t)

    def occluded(self, prep, o, d, tmax):
        return self._rays(o, d, tmax, True)[1] >= 0

    def frame(self, scene, cam, w, h, s):
        mat, alb = effects.materials(scene, s)
        cn = effects.corner_normals(scene)
        files = {"params.bin": effects_mega.params(scene, cam, s), "mat.bin": mat, "alb.bin": alb, "cn.bin": cn}
        for k, v in files.items():
            (self.dir / k).write_bytes(np.ascontiguousarray(v).tobytes())
        subprocess.run([str(self.exe), "frame", *(str(self.dir / f) for f in ("nodes.bin", "tris.bin", *files)),
                        str(effects_mega.flags(s)), str(s.spp), str(s.depth), str(s.seed), str(w), str(h),
                        str(self.dir / "frame.bin")], check=True, timeout=300)
        raw = (self.dir / "frame.bin").read_bytes()
        img = np.frombuffer(raw[:3 * w * h], np.uint8).reshape(h, w, 3)
        cnt = np.frombuffer(raw[3 * w * h:], np.uint32)
        return img, {k: int(cnt[i]) for i, k in enumerate(effects.RAY_TYPES)}


@pytest.fixture(scope="module")
def host_mega(tmp_path_factory):
    if GXX is None:
        pytest.skip("g++ not on PATH")
    return HostMega(tmp_path_factory.mktemp("mega"))


def test_params_layout():
    s = need_model("sphere+floor")
    cam = frame(s, 32, 24)
    st = effects.settings("ao", spp=4)
    p = effects_mega.params(s, cam, st)
    assert p.dtype == np.float32 and p.shape == (effects_mega.N_PARAMS,)  # struct FxParams
    assert p[20] == np.float32(s.ray_epsilon) and p[21] == np.float32(effects.AO_RADIUS * effects.diagonal(s))
    assert effects_mega.flags(effects.settings("ao,diffuse")) == 48
    assert set(effects_mega.FLAGS) == set(effects.EFFECTS)


def test_effects_mode_is_declared_and_checked():
    assert fast.FastBackend.effects_modes == ("wavefront", "mega")
    assert fast.FastBackend().effects_mode == fast.DEFAULT_EFFECTS_MODE == "mega"
    assert fast.FastBackend(effects_mode="mega").effects_mode == "mega"
    with pytest.raises(RtbenchError, match="unknown effects mode"):
        fast.FastBackend(effects_mode="nope")
    with pytest.raises(RtbenchError, match="whole warps"):  # before anything touches a GPU
        effects_mega.render_mega(fast.FastBackend(effects_mode="mega", block=(8, 3)), None, None, 64, 48,
                                 effects.settings("ao"))


@pytest.mark.parametrize("scene", ["sphere+floor", "cow+floor"])
@pytest.mark.parametrize("case", CASES, ids=[c[0] + (f"-{c[3]}" if c[3] else "") for c in CASES])
def test_megakernel_pixels_match_the_reference_on_the_cpu(host_mega, scene, case):
    """fx_pixel over a 40x30 frame: each ray type's count exactly the host pipeline's (traced by
    the same traversal), the image equal but for float rounding of the sums."""
    eff, spp, depth, mat = case
    s = need_model(scene)
    w, h = 40, 30
    cam = frame(s, w, h)
    st = effects.settings(eff, spp=spp, depth=depth, material=mat, seed=7)
    prep = host_mega.prepare(s)
    ref = effects.render_host(host_mega, prep, cam, w, h, st)
    img, rays = host_mega.frame(s, cam, w, h, st)
    assert rays == ref.rays
    diff = np.abs(img.astype(int) - ref.image.astype(int))
    assert diff.max() <= 1 and (diff > 0).mean() < 0.01, (diff.max(), (diff > 0).mean())


# ---- on the GPU ----

WHY = tracers.availability("cuda")


def needs_gpu(f):
    return pytest.mark.gpu(pytest.mark.skipif(WHY is not None, reason=f"cuda unavailable: {WHY}")(f))


GPU_CASES = [("ao", 16, 0, None), ("soft-shadows", 4, 0, None), ("diffuse", 16, 0, None),
             ("diffuse,shadows", 4, 0, None), ("reflection,refraction,shadows", 1, 4, "glass,mirror"),
             ("reflection,refraction,soft-shadows,ao,diffuse", 4, 4, None)]


@needs_gpu
@pytest.mark.parametrize("case", GPU_CASES, ids=[c[0] + (f"-{c[3]}" if c[3] else "") for c in GPU_CASES])
def test_mega_matches_wavefront_and_embree_on_the_gpu(case, reference):
    """The megakernel's frame on cow+floor at 320x240: the wavefront's ray counts exactly (the same
    trace kernel's traversal), its image but for rounding, and Embree's image within the compare's
    PSNR."""
    from rtbench.core.compare import PSNR_MIN_DB

    eff, spp, depth, mat = case
    s = need_model("cow+floor")
    cam = frame(s, 320, 240)
    st = effects.settings(eff, spp=spp, depth=depth, material=mat)
    mega, wave = fast.FastBackend(effects_mode="mega"), fast.FastBackend()
    prep = mega.prepare(s)
    a = effects.render_frame(mega, prep, cam, 320, 240, st)
    b = effects.render_frame(wave, prep, cam, 320, 240, st)
    # (the traversal inlined into another kernel may contract other products to FMA: a ray in
    # ten thousand may go another way, no more)
    assert a["rays"].keys() == b["rays"].keys()
    assert all(abs(a["rays"][k] - b["rays"][k]) <= max(2, 1e-4 * b["rays"][k]) for k in b["rays"]), (a["rays"], b["rays"])
    assert (a["image"] != b["image"]).any(axis=2).mean() < 0.01
    assert psnr(b["image"], a["image"]) >= PSNR_MIN_DB
    r = effects.render_frame(reference, reference.prepare(s), cam, 320, 240, st)
    assert psnr(r["image"], a["image"]) >= PSNR_MIN_DB
    assert a["frame_ms"] > 0


@needs_gpu
def test_mega_rows_and_recorded_frames(reference):
    """A band of rows is that band of the full frame; a recorded frame (the compare's) runs the
    wavefront, whose records the per-ray-type check needs."""
    s = need_model("cow+floor")
    cam = frame(s, 160, 120)
    st = effects.settings("ao,diffuse,shadows", spp=4)
    mega = fast.FastBackend(effects_mode="mega")
    prep = mega.prepare(s)
    full = effects.render_frame(mega, prep, cam, 160, 120, st)["image"]
    band = effects.render_frame(mega, prep, cam, 160, 120, st, rows=(30, 70))["image"]
    assert np.array_equal(band, full[30:70])
    rec = effects.render_frame(mega, prep, cam, 160, 120, st, record=True)
    assert rec["records"] and {r.type for r in rec["records"]} >= {"primary", "ao", "diffuse", "shadow"}
