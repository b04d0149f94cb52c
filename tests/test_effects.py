"""rtbench.core.effects: each effect's reference against hand-computed cases, today's frame
unchanged, the settings' checks, and the per-ray-type compare."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rtbench import tracers
from rtbench.core import effects
from rtbench.core.camera import AMBIENT, Camera, frame
from rtbench.core.errors import RtbenchError
from rtbench.core.scenes import from_arrays, load_scene

from conftest import need_model

F32 = np.float32


@pytest.fixture(scope="module")
def embree():
    return tracers.get("embree")


def quad(cx, y, cz, half):
    """Two triangles of a horizontal square (facing up) and their corner list."""
    v = [[cx - half, y, cz - half], [cx + half, y, cz - half], [cx + half, y, cz + half], [cx - half, y, cz + half]]
    return v, [[0, 3, 1], [1, 3, 2]]


def scene_of(parts, floor_part=None, color=(0.5, 0.5, 0.5)):
    """One scene from (vertices, faces) parts; the part index floor_part onwards is the 'floor'."""
    verts, faces, start = [], [], None
    for i, (v, f) in enumerate(parts):
        if i == floor_part:
            start = len(faces)
        faces += [[a + len(verts) for a in tri] for tri in f]
        verts += v
    s = from_arrays("test", verts, faces, color)
    s.floor_start = start
    return s


def down_camera(pos, light, direction=(0.0, -1.0, 0.0)):
    """A 1x1 camera at pos whose one ray goes along direction (image plane of size 0)."""
    return Camera(tuple(map(float, pos)), tuple(map(float, direction)), (1.0, 0.0, 0.0), (0.0, 0.0, 1.0), 0.0, 0.0,
                  tuple(map(float, light)))


def run(backend, scene, cam, s, w=1, h=1):
    prep = backend.prepare(scene)
    return effects.render_host(backend, prep, cam, w, h, s, record=True)


def recs(res, kind):
    return [r for r in res.records if r.type == kind]


# ---- the building blocks

def test_mirror_at_45_degrees():
    d = np.array([[1, -1, 0]], F32) / F32(math.sqrt(2))
    r = effects.reflect(d, np.array([[0, 1, 0]], F32))
    assert np.allclose(r, [[1 / math.sqrt(2), 1 / math.sqrt(2), 0]], atol=1e-7)
    # a ray straight down onto a mirror tilted 45 degrees leaves horizontally
    n = np.array([[1, 1, 0]], F32) / F32(math.sqrt(2))
    assert np.allclose(effects.reflect(np.array([[0, -1, 0]], F32), n), [[1, 0, 0]], atol=1e-7)


def test_refraction_snell_and_fresnel():
    n = np.array([[0, 1, 0]], F32)
    # normal incidence: straight through, R = R0 = 0.04
    r, fr, tir = effects.refract(np.array([[0, -1, 0]], F32), n, np.array([False]))
    assert np.allclose(r, [[0, -1, 0]]) and math.isclose(fr[0], 0.04, rel_tol=1e-5) and not tir[0]
    # 45 degrees into glass: sin t = sin 45 / 1.5
    d = np.array([[1, -1, 0]], F32) / F32(math.sqrt(2))
    r, fr, tir = effects.refract(d, n, np.array([False]))
    assert math.isclose(float(r[0, 0]), math.sin(math.radians(45)) / 1.5, rel_tol=1e-6) and r[0, 1] < 0
    c = math.cos(math.radians(45))
    assert math.isclose(float(fr[0]), 0.04 + 0.96 * (1 - c) ** 5, rel_tol=1e-5)


def test_total_internal_reflection():
    n = np.array([[0, 1, 0]], F32)  # facing the ray, which travels inside the glass
    a = math.radians(60)  # past the critical angle asin(1 / 1.5) = 41.8 degrees
    d = np.array([[math.sin(a), -math.cos(a), 0]], F32)
    _, fr, tir = effects.refract(d, n, np.array([True]))
    assert tir[0] and fr[0] == 1
    a = math.radians(30)  # below it: transmitted, leaving at asin(1.5 sin 30) = 48.6 degrees
    d = np.array([[math.sin(a), -math.cos(a), 0]], F32)
    r, _, tir = effects.refract(d, n, np.array([True]))
    assert not tir[0] and math.isclose(float(r[0, 0]), 1.5 * math.sin(a), rel_tol=1e-6)


def test_cosine_directions_are_unit_and_cosine_weighted():
    g = np.random.default_rng(0)
    n = effects.normalize(g.normal(size=(20000, 3)).astype(F32))
    u1, u2 = g.random(20000, dtype=F32), g.random(20000, dtype=F32)
    d = effects.cosine_dirs(n, u1, u2)
    assert np.allclose(np.linalg.norm(d, axis=1), 1, atol=1e-6)
    c = effects.dot3(d, n)
    assert (c >= -1e-6).all() and abs(float(c.mean()) - 2 / 3) < 0.01  # E[cos] = 2/3 under cos weighting


def test_sincos_polynomial():
    u = np.linspace(0, 1, 10001, endpoint=False, dtype=F32)
    s, c = effects._sincos_2pi(u)
    assert np.abs(s - np.sin(2 * np.pi * u.astype(np.float64))).max() < 3e-7
    assert np.abs(c - np.cos(2 * np.pi * u.astype(np.float64))).max() < 3e-7


# ---- hand-computed frames

def test_unoccluded_point_gets_ao_one(embree):
    s = scene_of([quad(0, 0, 0, 10)])
    cam = down_camera((0, 1, 0), (0, 10, 0))
    res = run(embree, s, cam, effects.settings("ao", spp=64))
    (r,) = recs(res, "ao")
    assert len(r.o) == 64 and not r.occluded.any()
    # ao = 1, direct N.L = 1 unshadowed: albedo * (AMBIENT + (1 - AMBIENT))
    assert res.image[0, 0].tolist() == [int(0.5 * 255 + 0.5)] * 3


def test_occluder_at_known_distance(embree):
    h, half = 2.0, 2.0
    s = scene_of([quad(0, 0, 0, 10), quad(0, h, 0, half)])
    cam = down_camera((0, 1, 0), (0, 10, 0))  # between floor and occluder, looking down
    # AO radius below the occluder's height: nothing in reach
    res = run(embree, s, cam, effects.settings("ao", spp=256, ao_radius=1.9))
    assert not recs(res, "ao")[0].occluded.any()
    # unbounded: the occluded fraction is the square's form factor from the point,
    # 4/pi X/sqrt(1+X^2) atan(X/sqrt(1+X^2)), X = half / h
    res = run(embree, s, cam, effects.settings("ao", spp=1024, ao_radius=1e6))
    x = half / h
    ff = 4 / math.pi * x / math.sqrt(1 + x * x) * math.atan(x / math.sqrt(1 + x * x))
    assert abs(float(recs(res, "ao")[0].occluded.mean()) - ff) < 0.04
    # the hard shadow ray: blocked at t = height of the occluder above the point's offset origin
    res = run(embree, s, cam, effects.settings("shadows"))
    (r,) = recs(res, "shadow")
    assert r.occluded.all() and math.isclose(float(r.tmax[0]), 10.0, rel_tol=1e-4)
    assert res.image[0, 0].tolist() == [int(0.5 * AMBIENT * 255 + 0.5)] * 3
    # soft shadows from a light far larger than the occluder's shadow? the light is small and the
    # occluder wide: every sample blocked; moved aside, none
    res = run(embree, s, cam, effects.settings("soft-shadows", spp=16))
    assert recs(res, "soft-shadow")[0].occluded.all()
    res = run(embree, s, down_camera((0, 1, 0), (30, 10, 0)), effects.settings("soft-shadows", spp=16))
    assert not recs(res, "soft-shadow")[0].occluded.any()


def test_mirror_sees_the_wall(embree):
    # a mirror tilted 45 degrees under the camera; a wall at x = 5 facing it, lit head on
    mirror = ([[-1, 1, -1], [1, -1, -1], [1, -1, 1], [-1, 1, 1]], [[0, 3, 1], [1, 3, 2]])
    wall = ([[5, -5, -5], [5, 5, -5], [5, 5, 5], [5, -5, 5]], [[0, 1, 3], [1, 2, 3]])
    s = scene_of([mirror, wall], floor_part=1, color=(0.8, 0.6, 0.4))
    cam = down_camera((0, 5, 0), (2, 0, 0))
    res = run(embree, s, cam, effects.settings("reflection", material="mirror,diffuse"))
    (r,) = recs(res, "reflection")
    assert np.allclose(r.d, [[1, 0, 0]], atol=1e-6) and math.isclose(float(r.o[0, 0] + r.t[0]), 5.0, rel_tol=1e-6)
    from rtbench.core.scenes import FLOOR_COLOR

    want = [int(min(1.0, a * b) * 255 + 0.5) for a, b in zip((0.8, 0.6, 0.4), FLOOR_COLOR)]
    assert np.abs(res.image[0, 0].astype(int) - want).max() <= 1


def test_glass_slab_transmits_straight_down(embree):
    # a ray at normal incidence through a glass slab: reflection (0.04) and refraction rays at
    # both faces, depth permitting; what comes through is (1 - R0)^2 of the floor's light
    slab = ([[-3, 2, -3], [3, 2, -3], [3, 2, 3], [-3, 2, 3], [-3, 1, -3], [3, 1, -3], [3, 1, 3], [-3, 1, 3]],
            [[0, 3, 1], [1, 3, 2], [4, 5, 7], [5, 6, 7]])
    s = scene_of([slab, quad(0, 0, 0, 10)], floor_part=1)
    cam = down_camera((0, 5, 0), (0.01, 0.5, 0))  # the light between slab and floor, above the floor
    res = run(embree, s, cam, effects.settings("refraction", depth=2, material="glass,diffuse"))
    refr = recs(res, "refraction")
    assert [r.bounce for r in refr] == [1, 2]
    assert all(np.allclose(r.d, [[0, -1, 0]], atol=1e-6) for r in refr)


def test_default_is_todays_frame(embree):
    numba = tracers.get("numba")
    s = need_model("cow")
    cam = frame(s, 64, 48)
    for b in (embree, numba):
        prep = b.prepare(s)
        assert np.array_equal(effects.render_host(b, prep, cam, 64, 48, effects.settings()).image,
                              b.render(prep, cam, 64, 48).image)


def test_seeded_and_deterministic(embree):
    s = load_scene("sphere+floor")
    cam = frame(s, 40, 30)
    prep = embree.prepare(s)
    a = effects.render_host(embree, prep, cam, 40, 30, effects.settings("ao,diffuse,soft-shadows", spp=2)).image
    b = effects.render_host(embree, prep, cam, 40, 30, effects.settings("ao,diffuse,soft-shadows", spp=2)).image
    c = effects.render_host(embree, prep, cam, 40, 30, effects.settings("ao,diffuse,soft-shadows", spp=2, seed=1)).image
    assert np.array_equal(a, b) and not np.array_equal(a, c)


@pytest.mark.parametrize("kw,msg", [({"effects": "ao,glow"}, "unknown effect 'glow'"), ({"effects": ""}, "no effects"),
                                    ({"spp": 0}, "spp must be"), ({"depth": -1}, "depth must be"),
                                    ({"material": "wood"}, "bad material"), ({"material": "glass,mirror,x"}, "bad material"),
                                    ({"ao_radius": -1.0}, "AO radius"), ({"seed": -3}, "seed")])
def test_bad_settings_are_one_line(kw, msg):
    with pytest.raises(RtbenchError, match=msg):
        effects.settings(**kw)


def test_default_materials_follow_the_effects():
    s = effects.settings("reflection,refraction")
    assert (s.material, s.floor_material) == ("glass", "diffuse")
    s = effects.settings("reflection")
    assert (s.material, s.floor_material) == ("mirror", "mirror")
    s = effects.settings("reflection,refraction", material="glass,mirror")
    assert (s.material, s.floor_material) == ("glass", "mirror")
    assert effects.settings("ao").material == "diffuse" and effects.settings("ao").floor_material == "diffuse"
    assert effects.settings("ao", material="glass").floor_material == "diffuse"


# ---- the per-ray-type compare

ALL = "reflection,refraction,soft-shadows,ao,diffuse,shadows"


@pytest.mark.parametrize("spec", ["cow+floor", "stanford-bunny+floor"])
def test_numba_passes_every_ray_type(spec, embree):
    from rtbench.core.compare import compare_effects

    s = need_model(spec)
    res = compare_effects(tracers.get("numba"), embree, s, 64, 48, effects.settings(ALL, spp=2))
    assert res["passed"], res["failures"]
    assert set(res["per_ray_type"]) == {"primary", "shadow", "soft-shadow", "reflection", "refraction", "ao", "diffuse"}
    assert all(r["rays"] > 0 and r["backend_rays_per_s"] for r in res["per_ray_type"].values())


class _BadAO:
    """numba with its occlusion answers flipped for rays shorter than 10 (the AO rays, radius 5)."""

    name = "bad-ao"

    def __init__(self):
        self.b = tracers.get("numba")

    def prepare(self, scene, bvh=None):
        return self.b.prepare(scene, bvh=bvh)

    def trace(self, prep, o, d, tmax=None):
        return self.b.trace(prep, o, d, tmax)

    def occluded(self, prep, o, d, tmax):
        occ = self.b.occluded(prep, o, d, tmax)
        return np.where(np.asarray(tmax) < 10, ~occ, occ)


def test_a_wrong_ray_type_fails_alone(embree):
    from rtbench.core.compare import compare_effects, format_effects_report

    s = need_model("cow+floor")
    r = compare_effects(_BadAO(), embree, s, 48, 36, effects.settings("ao", spp=2, ao_radius=5.0))
    assert not r["passed"] and all(f.startswith("ao ") or f.startswith("image") for f in r["failures"])
    assert r["per_ray_type"]["primary"]["hit_agreement"] == 1.0
    assert "FAILED" in format_effects_report(r)


def test_cli_render_and_compare_json(tmp_path):
    import json
    import subprocess
    import sys

    out = tmp_path / "x.png"
    cmd = [sys.executable, "-m", "rtbench.cli"]
    r = subprocess.run(cmd + ["render", "--scene", "sphere+floor", "--effects", "ao,soft-shadows,diffuse", "--spp", "2",
                              "--width", "32", "--height", "24", "--frames", "1", "--out", str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr and out.exists() and "ao" in r.stdout
    r = subprocess.run(cmd + ["compare", "--scene", "sphere+floor", "--effects", "reflection,refraction", "--depth", "2",
                              "--width", "32", "--height", "24", "--json"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert res["passed"] and {"primary", "reflection", "refraction"} <= set(res["per_ray_type"])
    bad = tmp_path / "bad.png"
    r = subprocess.run(cmd + ["render", "--scene", "sphere", "--effects", "ao,glow", "--out", str(bad)],
                       capture_output=True, text=True)
    assert r.returncode != 0 and r.stderr.count("\n") == 1 and "unknown effect 'glow'" in r.stderr and not bad.exists()


@pytest.mark.parametrize("eff", ["reflection,refraction,soft-shadows,ao,diffuse,shadows"])
def test_rows_reassemble_byte_for_byte(eff, embree):
    # every ray keyed by its image pixel, every weight by its ray: bands make the full frame
    s = need_model("cow+floor")
    cam = frame(s, 80, 60)
    prep = embree.prepare(s)
    st = effects.settings(eff, spp=2, material="glass,mirror")
    full = effects.render_host(embree, prep, cam, 80, 60, st).image
    bands = np.concatenate([effects.render_host(embree, prep, cam, 80, 60, st, rows=(y, y + 15)).image
                            for y in range(0, 60, 15)])
    assert np.array_equal(full, bands)


def test_a_device_style_ops_gives_the_host_image(embree):
    # the hooks the GPU's DeviceOps uses (scene arrays kept by the ops, its own rand), on numpy
    from rtbench.core import rng

    class Ops(effects.HostOps):
        def __init__(self, *a):
            super().__init__(*a)
            self.uploads = 0

        def scene_arrays(self, scene, mat, alb, cn):
            self.uploads += 1
            return scene.triangles, mat, alb, cn

        def rand(self, pixel, sample, bounce, seed, dim):
            out = [np.empty(len(pixel), F32) for _ in range(2)]
            for o, k in zip(out, (dim, dim + 1)):
                rng.rand_many_nb(np.asarray(pixel, np.int64), np.asarray(sample, np.int64), bounce, seed, k, o)
            return out

    s = need_model("cow+floor")
    cam = frame(s, 48, 36)
    prep = embree.prepare(s)
    st = effects.settings("reflection,refraction,soft-shadows,ao,diffuse", spp=2)
    ops = Ops(embree, prep)
    img = effects.render(ops, s, cam, 48, 36, st).image
    assert ops.uploads == 1 and np.array_equal(img, effects.render_host(embree, prep, cam, 48, 36, st).image)
