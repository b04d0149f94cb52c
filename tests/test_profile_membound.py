"""The memory-bound profile on the CPU: the table and figure from a synthetic sweep of three grid
sizes (tests/data/ncu/membound/), the big-scenes section that shows them, the ncu command line of
the sweep (a fake ncu) and the device script's sweep."""

from __future__ import annotations

import importlib.util
import json
import math
import shutil
from pathlib import Path
from types import SimpleNamespace

import pandas as pd
import pytest
import support

from rtbench.profile import membound, ncu

DATA = Path(__file__).parent / "data" / "ncu" / "membound"
ROOT = Path(__file__).resolve().parents[1]
L2 = 52428800


@pytest.fixture
def sweep(tmp_path):
    shutil.copytree(DATA / "raw", tmp_path / "sweep" / "raw")
    return tmp_path / "sweep"


def test_table_and_figure(sweep):
    lines = membound.write_outputs(sweep)
    assert (sweep / "memory_bound.png").stat().st_size > 0 and len(lines) == 4
    d = pd.read_csv(sweep / "memory_bound.csv")
    assert list(d.triangles) == [69451, 10000944, 153417259]  # exact counts, by size
    big = d.iloc[-1]
    assert big.scene == "grid:stanford-bunny:47x47" and big.kernel == "render_mega"  # the gate kernel left out
    assert big.l2_hit_pct == 48.2 and big.l1_hit_pct == 70.5 and big.dram_pct_of_peak == 58.0
    assert math.isclose(big.dram_gb_per_s, 610e6 / 314e3, rel_tol=1e-5)  # bytes / ns
    assert math.isclose(big.dram_peak_gb_per_s, 1280 * 2618489617.78 / 1e9, rel_tol=1e-5)
    assert big.l2_bytes == L2 and big.bvh_bytes == 5907390000 and math.isclose(big.bvh_over_l2, 5907390000 / L2, rel_tol=1e-5)
    assert math.isclose(big.kernel_ms, 0.314) and big.frame_ms == 0.31  # the fastest warm-up frame
    x, l2 = membound.l2_crossing(d)
    bpt = sorted(b / t for b, t in zip(d.bvh_bytes, d.triangles))[1]
    assert l2 == L2 and math.isclose(x, L2 / bpt, rel_tol=1e-4) and 1e6 < x < 2e6
    cap = membound.caption(d)
    assert "falls from 95.5% to 48.2%" in cap and "rises from 0.6% to 58.0% of peak" in cap
    assert "50 MiB L2 at about 1.37M triangles" in cap or "50 MiB L2 at about 1.36M triangles" in cap


def test_l2_from_target_json_when_ncu_lacks_the_attribute(sweep):
    raw = sweep / "raw" / "cuda-bunny-grid-1x1-1920x1080" / "ncu_raw.csv"
    raw.write_text(raw.read_text(encoding="utf-8").replace('"52,428,800"', '""'), encoding="utf-8")
    d = membound.build_table(sweep)
    assert d.l2_bytes.iloc[0] == L2  # from target.json's device facts


def test_empty_folder_is_one_line(tmp_path):
    from rtbench.core.errors import RtbenchError

    with pytest.raises(RtbenchError, match="no profiled frame"):
        membound.write_outputs(tmp_path)


def test_big_scenes_section_shows_the_profile(sweep, tmp_path):
    from rtbench import kinds

    run = tmp_path / "run"
    shutil.copytree(sweep, run / "memory-bound")
    membound.write_outputs(run / "memory-bound")
    k = kinds.get("big-scenes")
    big = pd.read_csv(ROOT / "results" / "gpu-big-scenes" / "big_scenes.csv")
    for table in ({"big_scenes": big}, {}):  # beside the run's tables, or alone
        data = SimpleNamespace(path=run, tables=table)
        tables = {**table, **k.tables(data)}
        assert list(tables["big_scenes_memory_bound"].index) == ["grid:stanford-bunny:1x1", "grid:stanford-bunny:12x12",
                                                                 "grid:stanford-bunny:47x47"]
        figs = k.figures(data, tables, tmp_path / "figures")
        assert figs["fig_big_memory_bound"].is_file()
        (sec,) = k.sections(data, tables, figs)
        shown = {b[1]: b for b in sec.blocks if b[0] in ("figure", "table")}
        assert "fig_big_memory_bound" in shown and "big_scenes_memory_bound" in shown
        cap = shown["fig_big_memory_bound"][3]
        assert "from 69,451 to 153M triangles" in cap and "48.2%" in cap and "50 MiB L2" in cap
        assert ("fig_big_fps" in shown) == bool(table)


def test_big_scenes_section_without_the_profile(tmp_path):
    from rtbench import kinds

    k = kinds.get("big-scenes")
    big = pd.read_csv(ROOT / "results" / "gpu-big-scenes" / "big_scenes.csv")
    data = SimpleNamespace(path=tmp_path, tables={"big_scenes": big})
    assert "big_scenes_memory_bound" not in k.tables(data)
    assert k.sections(SimpleNamespace(path=tmp_path, tables={}), {}, {}) == []


def _fake_ncu(tmp_path, monkeypatch, reject="sass__"):
    known = "\\n".join(m.split(".")[0] + "  x" for m in membound.METRICS if not m.startswith("device__"))
    text = (support.FAKE_NCU
            .replace('print("dram__bytes_read  bytes\\nsmsp__inst_executed  inst")', f'print("{known}")')
            .replace('"sass__" in', f'"{reject}" in'))
    assert f'print("{known}")' in text
    support.fake_ncu(tmp_path, monkeypatch, (DATA / "raw" / "cuda-bunny-grid-1x1-1920x1080" / "ncu_raw.csv")
                     .read_text(encoding="utf-8"), text)
    ncu.query_metrics.cache_clear()


@pytest.mark.parametrize("reject", ["sass__", "device__"])
def test_sweep_ncu_command_line(tmp_path, monkeypatch, reject):
    """Only the sweep's metrics, no section set, the named builder, one launch in the profiled range;
    device attributes ncu does not list are tried, then left out; only the raw page is exported."""
    _fake_ncu(tmp_path, monkeypatch, reject)
    raw = ncu.profile_backend("numba", "sphere", 16, 12, tmp_path / "p" / "raw" / "f", builder="thesis", warmup=1,
                              kernel_regex="^render_mega$", launch_count=1, from_start=False, section_set=None,
                              metrics=membound.METRICS)
    calls = (tmp_path / "args.txt").read_text(encoding="utf-8").splitlines()
    plain = [m for m in membound.METRICS if not m.startswith("device__")]
    want = membound.METRICS if reject == "sass__" else plain  # the fake logs the call it runs
    (call,) = calls
    a = call.split()
    assert "--set" not in a and a[a.index("--metrics") + 1] == ",".join(want)
    assert "--profile-from-start off" in call and "--launch-count 1" in call and "regex:^render_mega$" in call
    assert "--builder thesis" in call
    log = (raw / "ncu_log.txt").read_text(encoding="utf-8")
    tried = [ln for ln in log.splitlines() if ln.startswith("$ ") and "--metrics" in ln]
    assert len(tried) == (1 if reject == "sass__" else 2)
    assert log.count("--import") == 1 and "--page source" not in log
    meta = json.loads((raw / "target.json").read_text(encoding="utf-8"))
    assert meta["builder"] == "thesis" and meta["ncu"]["set"] is None
    row = membound.frame_row(raw)
    assert row["l2_hit_pct"] == 95.5 and row["triangles"] == meta["triangles"]


def test_device_script_sweep(tmp_path, monkeypatch):
    """--sweep profiles cuda's frame on the five grid sizes with the GPU's lbvh build and the few
    metrics, then writes memory_bound.csv and .png."""
    from rtbench import profile as prof

    spec = importlib.util.spec_from_file_location("gpu_roofline", ROOT / "benchmarks" / "gpu_roofline.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    calls = []

    def fake(backend, scene, w, h, raw_dir, **kw):
        calls.append((backend, scene, w, h, kw))
        n = scene.rsplit(":", 1)[1].split("x")[0]
        src = DATA / "raw" / f"cuda-bunny-grid-{n}x{n}-1920x1080"
        if src.is_dir():
            shutil.copytree(src, raw_dir)
        else:
            raise prof.ncu.RtbenchError("ncu failed on cuda: test")
        return raw_dir

    monkeypatch.setattr(prof, "profile_backend", fake)
    out = tmp_path / "out"
    rc = mod.main(["--sweep", "--out", str(out)])
    assert rc == 1  # two of the five sizes have no fixture: written down, the others profiled
    assert [c[1] for c in calls] == [f"grid:stanford-bunny:{n}x{n}" for n in (1, 4, 12, 32, 47)]
    for backend, _, w, h, kw in calls:
        assert backend == "cuda" and (w, h) == (1920, 1080) and kw["builder"] == "lbvh"
        assert kw["metrics"] == membound.METRICS and kw["section_set"] is None and kw["kernel_regex"] == "^render_mega$"
    st = json.loads((out / "status.json").read_text(encoding="utf-8"))
    assert sum(s["status"] == "profiled" for s in st.values()) == 3
    assert len(pd.read_csv(out / "memory_bound.csv")) == 3 and (out / "memory_bound.png").is_file()
    assert mod.main(["--sweep", "--frames", "cow-1024x768", "--out", str(out)]) == 2  # not a sweep frame
