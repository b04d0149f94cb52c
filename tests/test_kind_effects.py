"""The effects kind (rtbench.kinds.effects): a tiny run's rows, per-ray-type rows, images, tables,
figures and the report section; the shipped experiment is in `all`."""

from __future__ import annotations

import io

import pandas as pd

from rtbench import experiments as exps
from rtbench import kinds, outputs, runner
from rtbench.kinds import effects as fx

TINY = """
title = "tiny effects"
kind = "effects"
scenes = ["sphere+floor"]
resolutions = ["40x30"]
warmup = 0
repeats = 1
"""


def test_shipped_experiment_is_in_all_and_validates():
    spec = exps.load("effects")
    assert spec["kind"] == "effects" and "stanford-bunny+floor" in spec["scenes"] and "1920x1080" in spec["resolutions"]
    assert "effects" in [s["name"] for s in exps.expand(["all"])]
    assert set(fx.CASES) >= {"ao", "diffuse", "glass-on-mirror", "soft-shadows", "reflection", "refraction"}
    assert fx.case_settings("glass-on-mirror").depth == 4 and fx.case_settings("ao").spp == 16


def test_tiny_run(tmp_path):
    p = tmp_path / "fxtiny.toml"
    p.write_text(TINY)
    out = tmp_path / "run"
    s = runner.run([str(p)], out, backends="numba,embree", stream=io.StringIO())
    tables, figures = outputs.make(out)
    assert not s["failures"]
    df = pd.read_csv(out / "effects.csv")
    assert len(df) == 2 * len(fx.CASES) and df.passed.all() and (df.fps > 0).all()
    assert df[df.case == "shadows"].own_frame_fps.notna().all()
    rays = pd.read_csv(out / "effects_rays.csv")
    ao = rays[(rays.case == "ao") & (rays.backend == "numba")]
    assert set(ao.ray_type) == {"primary", "ao"} and (ao.occlusion_agreement.dropna() >= 0.999).all()
    assert (rays.backend_rays_per_s > 0).all()
    assert len(list((out / "effects").glob("*.png"))) == 2 * len(fx.CASES)
    assert (out / "table_effects.csv").is_file()
    for f in ("fig_effects_rays", "fig_effects_images"):
        assert (out / "figures" / f"{f}.png").is_file(), f
    secs = kinds.get("effects").sections(None, tables, figures)
    assert secs and secs[0].title == "Beyond the thesis: chapter 2's effects"
    assert kinds.get("effects").failed({"effects": df}) == []
    bad = df.assign(passed=False, failures="ao occlusion_agreement 0.5 < 0.999")
    assert len(kinds.get("effects").failed({"effects": bad})) == len(df)
