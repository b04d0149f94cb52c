"""The roofline and the limits of the headline frames, on the CPU from a recorded profile folder
(tests/data/ncu/headline/: synthetic ncu CSVs of the four frames, one without the peak metrics so
that the fallbacks run), the real stored H100 profile (tests/data/ncu/cuda-thesis/), the target's
effects frame and the device script's frame list."""

from __future__ import annotations

import importlib.util
import json
import math
import shutil
from pathlib import Path

import pytest
import support

from rtbench.profile import ncu, roofline, tables, write_outputs

DATA = Path(__file__).parent / "data" / "ncu"
HEADLINE = DATA / "headline"
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def headline(tmp_path):
    shutil.copytree(HEADLINE / "raw", tmp_path / "raw")
    return tmp_path


def test_roofline_and_limits_tables(headline):
    t = tables.build_tables(headline)
    r = t["roofline"]
    assert len(r) == 8 and set(r["level"]) == {"DRAM", "L2"}  # four frames x two levels
    ao = r[(r["backend"] == "cuda-ao16-bunny-floor-1920x1080") & (r["level"] == "DRAM")].iloc[0]
    assert ao["frame"].startswith("AO 16 spp") and ao["kernels"] == "effects_mega"  # cupy_fill and gate left out
    flop = 210e6 + 260e6 + 2 * 1150e6  # add + mul + 2 fma
    assert ao["fp32_flop"] == flop and math.isclose(ao["flop_per_s"], flop / 0.86e-3)
    assert ao["bytes"] == 310e6 and math.isclose(ao["intensity_flop_per_byte"], flop / 310e6)
    assert math.isclose(ao["peak_fp32_flop_per_s"], 2 * 16896 * 1.755e9)  # at the clock the kernel ran
    assert math.isclose(ao["peak_bytes_per_s"], 1280 * 2618489617.78)
    assert ao["peak_bytes_source"].startswith("ncu:")
    attain = min(ao["peak_fp32_flop_per_s"], ao["intensity_flop_per_byte"] * ao["peak_bytes_per_s"])
    assert math.isclose(ao["attainable_flop_per_s"], attain)
    assert math.isclose(ao["pct_of_attainable"], 100 * ao["flop_per_s"] / attain)
    assert ao["roof"] == ("bandwidth" if ao["intensity_flop_per_byte"] < ao["ridge_flop_per_byte"] else "fp32")
    l2 = r[(r["backend"] == "cuda-ao16-bunny-floor-1920x1080") & (r["level"] == "L2")].iloc[0]
    assert l2["bytes"] == 2.9e9 and math.isclose(l2["peak_bytes_per_s"], 5120 * 1709206784.82)
    # the frame without peaks: DRAM from the device attributes, DRAM bytes read + write, FP32 from rtbench's facts
    cow = r[(r["backend"] == "cuda-cow-1024x768")].set_index("level")
    assert math.isclose(cow.loc["DRAM", "peak_bytes_per_s"], 2619e6 * 2 * 5120 / 8)
    assert "device attributes" in cow.loc["DRAM", "peak_bytes_source"]
    assert cow.loc["DRAM", "bytes"] == 2_600_000
    assert math.isclose(cow.loc["DRAM", "peak_fp32_flop_per_s"], 66908.16e9)
    assert math.isnan(cow.loc["L2", "peak_bytes_per_s"]) and cow.loc["L2", "roof"] == "n/a"

    lim = t["limits"].set_index("backend")
    assert len(lim) == 4
    a = lim.loc["cuda-ao16-bunny-floor-1920x1080"]
    assert a["registers_per_thread"] == 64 and a["achieved_occupancy_pct"] == 41.5
    assert a["occupancy_limiter"] == "registers"  # 4 blocks of 256 at 64 registers, against 8 by warps
    assert a["threads_per_warp_inst"] == 21.7 and math.isclose(a["warp_execution_efficiency_pct"], 100 * 21.7 / 32)
    assert a["stall_1"] == "long_scoreboard (memory dependency)"
    assert math.isclose(a["stall_1_share"], 5200 / (5200 + 3100 + 900 + 700))
    assert math.isclose(a["grays_per_s"], 6.15e6 / 0.86e6)
    assert math.isclose(a["dram_bytes_per_ray"], 310e6 / 6.15e6)
    g = lim.loc["cuda-glass-cow-mirror-1024x768"]
    assert g["occupancy_limiter"] == "registers" and g["stall_1"].startswith("long_scoreboard")


def test_outputs_hold_the_roofline_figure_and_tables(headline):
    write_outputs(headline)
    for f in ("roofline.csv", "limits.csv", "roofline.png", "kernels.csv", "summary.md", "fig5_6_stalls.png"):
        assert (headline / f).is_file() and (headline / f).stat().st_size > 0, f
    s = (headline / "summary.md").read_text(encoding="utf-8")
    assert "## cuda-glass-cow-mirror-1024x768" in s and "**Limits (ncu).**" in s and "**Roofline, L2.**" in s
    assert "capped by registers" in s
    import pandas as pd

    k = pd.read_csv(headline / "kernels.csv")
    assert {"warp_execution_efficiency_pct", "dram_bytes", "peak_fp32_flop_per_s", "occupancy_limiter"} <= set(k)


def test_report_section_shows_the_roofline_first(headline, tmp_path):
    from types import SimpleNamespace

    from rtbench import kinds

    write_outputs(headline)
    run = tmp_path / "run"
    shutil.copytree(headline, run / "profile")
    (sec,) = kinds.get("profile").sections(SimpleNamespace(path=run), {}, {})
    text = repr(vars(sec))
    assert "profile_roofline" in text and "profile_limits" in text
    assert text.index("profile_roofline") < text.index("profile_fig5_5_flops")


def test_roofline_of_the_real_h100_profile(tmp_path):
    """The stored ncu run (full set, H100) holds every roof: all from ncu, none from the table."""
    shutil.copytree(DATA / "cuda-thesis", tmp_path / "raw" / "cuda-thesis")
    r = tables.build_tables(tmp_path)["roofline"].set_index("level")
    assert all(s.startswith("ncu") for s in r["peak_bytes_source"]) and r["peak_fp32_source"].iloc[0].startswith("ncu")
    assert 3.0e12 < r.loc["DRAM", "peak_bytes_per_s"] < 3.6e12  # H100 SXM HBM3: 3.35 TB/s
    assert 50e12 < r.loc["DRAM", "peak_fp32_flop_per_s"] < 70e12
    assert r.loc["L2", "bytes"] == 27597632 and r.loc["DRAM", "bytes"] == 600064 + 90368  # read + write


def test_peak_table_by_gpu_name():
    rec = {"metrics": {"device__attribute_display_name": "NVIDIA H200"}, "units": {}}
    p = roofline.peaks(rec, {})
    assert p["peak_dram_bytes_per_s"] == 4.8e12 and "datasheet" in p["peak_dram_source"]
    p = roofline.peaks({"metrics": {}, "units": {}}, {"device": {"gpu": "Some GPU"}})
    assert math.isnan(p["peak_fp32_flop_per_s"]) and p["peak_fp32_source"] == "unknown"


def test_new_metrics_are_asked_for():
    for m in ("smsp__thread_inst_executed_per_inst_executed.ratio", "dram__bytes.sum", "lts__t_bytes.sum",
              "sm__warps_active.avg.pct_of_peak_sustained_active", "dram__bytes.sum.peak_sustained",
              "sm__sass_thread_inst_executed_op_ffma_pred_on.sum.peak_sustained", "lts__cycles_elapsed.avg.per_second"):
        assert m in ncu.EXTRA_METRICS, m


def test_target_effects_args():
    assert ncu.target_effects_args(None) == []
    assert ncu.target_effects_args({"effects": "ao", "spp": 16, "depth": 0}) == ["--effects", "ao", "--spp", 16,
                                                                                  "--depth", 0]
    with pytest.raises(Exception, match="bad effects frame"):
        ncu.target_effects_args({"effects": "ao", "sp": 3})


def test_target_renders_an_effects_frame(tmp_path):
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "rtbench.profile.target", "--scene", "sphere+floor", "--backend", "numba",
                        "--width", "16", "--height", "12", "--warmup", "1", "--effects", "ao", "--spp", "2",
                        "--depth", "0", "--label", "AO test", "--meta", str(tmp_path / "t.json")],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    m = json.loads((tmp_path / "t.json").read_text(encoding="utf-8"))
    assert m["frame"] == "AO test" and m["effects"].startswith("ao spp 2")
    assert m["counters"]["ao_rays"] > 0 and m["rays"] == sum(m["counters"].values())
    r = subprocess.run([sys.executable, "-m", "rtbench.profile.target", "--scene", "sphere", "--backend", "numba",
                        "--effects", "glow"], capture_output=True, text=True, timeout=600)
    assert r.returncode != 0 and r.stderr.startswith("profile_target: error: unknown effect 'glow'")


def test_device_script_frames():
    spec = importlib.util.spec_from_file_location("gpu_roofline", ROOT / "benchmarks" / "gpu_roofline.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    names = [f["name"] for f in mod.FRAMES]
    assert len(names) == 4 and len(set(names)) == 4
    ao = next(f for f in mod.FRAMES if f["effects"] and f["effects"]["effects"] == "ao")
    assert ao["scene"] == "stanford-bunny+floor" and ao["effects"]["spp"] == 16 and (ao["width"], ao["height"]) == (1920, 1080)
    from rtbench.core import effects

    for f in mod.FRAMES:
        if f["effects"]:
            effects.settings(**f["effects"])  # valid settings


def test_profile_backend_passes_an_effects_frame_to_the_target(tmp_path, monkeypatch):
    """With the fake ncu (tests/support.py): the effects frame reaches the target, one launch
    of the named kernel inside the profiled range."""
    support.fake_ncu(tmp_path, monkeypatch, (HEADLINE / "raw" / "cuda-ao16-bunny-floor-1920x1080" / "ncu_raw.csv")
                     .read_text(encoding="utf-8"))
    raw = ncu.profile_backend("numba", "sphere+floor", 16, 12, tmp_path / "p" / "raw" / "ao", warmup=1,
                              kernel_regex="^effects_mega$", launch_count=1, from_start=False,
                              effects={"effects": "ao", "spp": 2, "depth": 0}, label="AO frame")
    (call,) = (tmp_path / "args.txt").read_text(encoding="utf-8").splitlines()
    assert "--profile-from-start off" in call and "--launch-count 1" in call and "regex:^effects_mega$" in call
    assert "--effects ao --spp 2 --depth 0" in call
    meta = json.loads((raw / "target.json").read_text(encoding="utf-8"))
    assert meta["frame"] == "AO frame" and meta["counters"]["ao_rays"] > 0
    write_outputs(tmp_path / "p")
    assert (tmp_path / "p" / "roofline.png").is_file()
