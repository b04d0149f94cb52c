"""rtbench profile on CPU: parsing of stored Nsight Compute output (tests/data/ncu/, captured on the
device machine), the tidy tables, the plots, the summary, the heat map from numba and the error
paths without ncu or without a GPU."""

from __future__ import annotations

import csv
import io
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import support

from rtbench import profile as prof
from rtbench.cli import main
from rtbench.core.errors import RtbenchError
from rtbench.profile import ncu, parse, tables, write_outputs

DATA = Path(__file__).parent / "data" / "ncu"
STORED = sorted(p.parent for p in DATA.glob("*/ncu_raw.csv"))


def _synthetic_csv(kernels=(("render", 2.5e6),)) -> str:
    """ncu --csv --page raw as documented: application/ncu lines first, header, units, one row a kernel."""
    metrics = {
        "gpu__time_duration.sum": "ns",
        "smsp__sass_thread_inst_executed_op_fadd_pred_on.sum": "inst",
        "smsp__sass_thread_inst_executed_op_fmul_pred_on.sum": "inst",
        "smsp__sass_thread_inst_executed_op_ffma_pred_on.sum": "inst",
        "smsp__sass_thread_inst_executed_op_dfma_pred_on.sum": "inst",
        "smsp__pcsamp_warps_issue_stalled_long_scoreboard": "",
        "smsp__pcsamp_warps_issue_stalled_long_scoreboard_not_issued": "",
        "smsp__pcsamp_warps_issue_stalled_wait": "",
        "smsp__pcsamp_warps_issue_stalled_selected": "",
        "smsp__average_warps_issue_stalled_barrier_per_issue_active.ratio": "ratio",
        "sass__inst_executed_per_opcode": "inst",
        "l1tex__t_sectors_pipe_lsu_mem_global_op_ld.sum": "sector",
        "launch__registers_per_thread": "register/thread",
    }
    ids = ["ID", "Process ID", "Process Name", "Host Name", "Kernel Name", "Context", "Stream", "Block Size",
           "Grid Size", "Device", "CC"]
    buf = io.StringIO()
    buf.write("==PROF== Connected to process 42 (/usr/bin/python3.12)\nprofile_target: cuda-thesis cow\n")
    w = csv.writer(buf, quoting=csv.QUOTE_ALL, lineterminator="\n")
    w.writerow(ids + list(metrics))
    w.writerow([""] * len(ids) + list(metrics.values()))
    for i, (name, ns) in enumerate(kernels):
        w.writerow([str(i), "42", "python3.12", "127.0.0.1", name, "1", "7", "(16, 16, 1)", "(64, 48, 1)", "0", "9.0",
                    f"{ns:,.0f}", "1,000", "2000", "3000", "0", "600", "590", "300", "100", "0.5",
                    "(FFMA: 10; IMAD: 30; SHF: 8; LDG: 9)", "4000", "40"])
    return buf.getvalue()


def _profile_dir(tmp_path, text, meta=None, backend="cuda-thesis"):
    raw = tmp_path / "raw" / backend
    raw.mkdir(parents=True)
    (raw / "ncu_raw.csv").write_text(text)
    meta = meta or {"scene": "cow", "width": 64, "height": 48, "rays": 4000,
                    "counters": {"nodes_visited": 30000, "tris_tested": 10000},
                    "device": {"gpu": "test GPU", "sms": 2, "clock_mhz": 1000.0, "fp32_peak_gflops": 512.0}}
    (raw / "target.json").write_text(json.dumps(meta))
    np.savez_compressed(raw / "heat.npz", heat=np.arange(48 * 64).reshape(48, 64) % 50)
    return tmp_path


# ---------------------------------------------------------------- parsing

def test_raw_csv_skips_noise_reads_units_and_thousands():
    recs = parse.read_raw_csv(_synthetic_csv([("render", 2.5e6), ("cupy_sum", 1e4)]))
    assert [r["kernel"] for r in recs] == ["render", "cupy_sum"]
    r = recs[0]
    assert r["metrics"]["gpu__time_duration.sum"] == 2.5e6  # "2,500,000"
    assert r["metrics"]["smsp__sass_thread_inst_executed_op_fadd_pred_on.sum"] == 1000.0
    assert r["units"]["gpu__time_duration.sum"] == "ns"
    assert r["block"] == "(16, 16, 1)"
    assert parse.is_frame_kernel(recs[0]["kernel"]) and not parse.is_frame_kernel(recs[1]["kernel"])
    assert not parse.is_frame_kernel("gate") and parse.is_frame_kernel("render_mega")


def test_raw_csv_rejects_other_text():
    with pytest.raises(RtbenchError, match="not Nsight Compute raw CSV"):
        parse.read_raw_csv("==PROF== nothing profiled\n")
    header = _synthetic_csv().split("\n")
    with pytest.raises(RtbenchError, match="no profiled kernel"):
        parse.read_raw_csv("\n".join(header[:4]))  # header and units, no kernel


def test_flops_count_fma_twice_and_gflops_against_peak():
    rec = parse.read_raw_csv(_synthetic_csv())[0]
    rows = {(r["precision"], r["kind"]): r for r in tables.flop_rows(rec)}
    assert rows[("fp32", "fma")]["flop"] == 6000 and rows[("fp32", "add")]["flop"] == 1000
    assert rows[("fp64", "fma")]["flop"] == 0
    assert math.isclose(sum(r["share"] for r in rows.values()), 1.0)
    k = tables.kernel_row(rec, {"device": {"fp32_peak_gflops": 512.0, "sms": 2, "clock_mhz": 1000.0}})
    assert k["fp32_flop"] == 9000
    assert math.isclose(k["fp32_gflops"], 9000 / 2.5e6)  # FLOP per ns = GFLOP/s
    assert math.isclose(k["fp32_pct_of_peak"], 100 * 9000 / 2.5e6 / 512)
    assert k["registers_per_thread"] == 40


def test_stalls_prefer_sampling_and_leave_issued_out_of_the_shares():
    rec = parse.read_raw_csv(_synthetic_csv())[0]
    rows = tables.stall_rows(rec)
    by = {r["reason"]: r for r in rows}
    assert set(by) == {"long_scoreboard", "wait", "selected"}  # not_issued and the ratio family left out
    assert all(r["family"] == "pcsamp" for r in rows)
    assert math.isclose(by["long_scoreboard"]["share"], 600 / 900)
    assert math.isnan(by["selected"]["share"])
    assert by["long_scoreboard"]["thesis_name"] == "memory dependency"
    assert by["wait"]["thesis_name"] == "execution dependency"


@pytest.mark.parametrize("sass, cat", [
    ("IMAD.SHL.U32 R2, R0, 0x4, RZ", "int shift"),
    ("SHF.R.U32.HI R3, RZ, 0x1, R3", "int shift"),
    ("LEA R4, P0, R2, c[0x0][0x160], 0x4", "int shift+add (LEA)"),
    ("IMAD.MOV.U32 R1, RZ, RZ, c[0x0][0x28]", "int move"),
    ("IMAD.WIDE R2, R5, 0x30, R2", "int mul/mad"),
    ("IADD3 R0, R0, 0x1, RZ", "int add"),
    ("UIADD3 UR4, UR4, 0x1, URZ", "int add"),
    ("FFMA R6, R7, R8, R6", "fp32 fma"),
    ("FSETP.GEU.AND P0, PT, R2, RZ, PT", "fp32 compare/min/max"),
    ("MUFU.RCP R9, R3", "fp32 special (rcp/sqrt)"),
    ("LDG.E.128.CONSTANT R8, desc[UR4][R2.64]", "load global"),
    ("LDL R4, [R1+0x8]", "load local (stack)"),
    ("@P0 BRA 0x7f0", "control"),
    ("@!P1 EXIT", "control"),
    ("STG.E desc[UR4][R2.64], R5", "store"),
    ("WHATEVER R0", "other"),
])
def test_opcode_classes(sass, cat):
    assert parse.classify_opcode(sass)[0] == cat


def test_instances_both_notations():
    assert parse.parse_instances("(FFMA: 1,234; IMAD: 5)") == {"FFMA": 1234.0, "IMAD": 5.0}
    assert parse.parse_instances("FFMA:3;IADD3:4") == {"FFMA": 3.0, "IADD3": 4.0}
    assert parse.parse_instances(12.0) == {}


def test_query_metrics_and_filter():
    text = ("Device GH100\n------------------- ------------\nMetric Name         Metric Description\n"
            "dram__bytes_read     # of bytes read from DRAM\nsmsp__inst_executed  # of warp instructions\n")
    known = ncu.parse_query_metrics(text)
    assert known == {"dram__bytes_read", "smsp__inst_executed"}
    assert ncu.usable_metrics(["dram__bytes_read.sum", "lts__nothing.sum"], known) == ["dram__bytes_read.sum"]
    assert ncu.usable_metrics(["x__y.sum"], None) == ["x__y.sum"]


def test_source_page_mix():
    text = ('"Kernel Name: render"\n"# Address","Source","Instructions Executed","Thread Instructions Executed"\n'
            '"0","IMAD.SHL.U32 R2, R0, 0x4, RZ","10","320"\n"16","FFMA R1, R2, R3, R1","10","300"\n'
            '"32","@P0 BRA 0x40","10","0"\n')
    mix = parse.read_source_csv(text)
    assert mix == {"render": {"int shift": 320.0, "fp32 fma": 300.0}}


# ---------------------------------------------------------------- tables, plots, summary

def test_outputs_from_raw(tmp_path):
    d = _profile_dir(tmp_path, _synthetic_csv([("render", 2.5e6), ("cupy_sum", 1e4)]))
    lines = write_outputs(d)
    for f in ("kernels.csv", "flops.csv", "stalls.csv", "instructions.csv", "bytes_per_ray.csv", "meta.json",
              "summary.md", "fig5_5_flops.png", "fig5_6_stalls.png", "fig5_7_instructions.png",
              "bytes_per_ray.png", "heat_cuda-thesis.png"):
        assert (d / f).is_file() and (d / f).stat().st_size > 0, f
    assert not list(d.glob("*.tmp*")) and not list(d.glob(".*"))
    import pandas as pd

    k = pd.read_csv(d / "kernels.csv")
    assert list(k["kernel"]) == ["render", "cupy_sum"] and list(k["frame_kernel"]) == [True, False]
    b = pd.read_csv(d / "bytes_per_ray.csv")
    row = b[b["level"] == "L1 global loads"].iloc[0]
    assert row["bytes"] == 4000 * 32 and row["bytes_per_ray"] == 32  # the frame kernel's sectors, not cupy's
    assert row["bytes_per_fetch"] == row["bytes"] / 40000
    s = (d / "summary.md").read_text()
    assert "## cuda-thesis" in s and "memory dependency" in s and "thesis's order holds" in s
    assert "heat_cuda-thesis.png" in s
    assert any("cuda-thesis" in ln and "GFLOP/s" in ln for ln in lines)


def test_frame_totals_leave_helpers_out(tmp_path):
    d = _profile_dir(tmp_path, _synthetic_csv([("render", 2.5e6), ("cupy_sum", 1e4)]))
    t = tables.frame_totals(tables.build_tables(d))["cuda-thesis"]
    assert t["kernels"] == ["render"] and t["duration_ms"] == 2.5
    assert t["fp32_flop"] == 9000


# ---------------------------------------------------------------- the command

def test_no_ncu_is_one_line_and_writes_nothing(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("RTBENCH_NCU", raising=False)
    monkeypatch.setenv("PATH", str(tmp_path))
    monkeypatch.setenv("CUDA_HOME", str(tmp_path))
    monkeypatch.setattr(Path, "is_file", lambda self: False)
    out = tmp_path / "p"
    rc = main(["profile", "--scene", "cow", "--backend", "cuda-thesis", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "ncu" in err[0] and "--heatmap-only" in err[0]
    assert not out.exists()


def test_cpu_or_missing_gpu_backend_is_refused(tmp_path, monkeypatch, capsys):
    fake = tmp_path / "ncu"
    fake.write_text("#!/bin/sh\nexit 1\n")
    fake.chmod(0o755)
    monkeypatch.setenv("RTBENCH_NCU", str(fake))
    rc = main(["profile", "--backend", "numba", "--out", str(tmp_path / "p")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "CPU backend" in err[0]
    from rtbench import tracers
    if tracers.availability("cuda-thesis") is not None:  # a CPU-only machine: no GPU, one line
        rc = main(["profile", "--backend", "cuda-thesis", "--out", str(tmp_path / "p")])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1 and "cuda-thesis" in err[0]
    assert not (tmp_path / "p").exists()


def test_reparse_needs_raw(tmp_path, capsys):
    assert main(["profile", "--reparse", "--out", str(tmp_path)]) == 2
    assert "raw" in capsys.readouterr().err


def test_heatmap_only_numba(tmp_path, capsys):
    out = tmp_path / "p"
    rc = main(["profile", "--heatmap-only", "--scene", "sphere", "--backend", "numba", "--width", "48",
               "--height", "32", "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    heat = np.load(out / "raw" / "numba" / "heat.npz")["heat"]
    assert heat.shape == (32, 48) and heat.min() >= 1  # every ray visits at least the root
    assert (out / "heat_numba.png").stat().st_size > 0
    assert "numba: mean" in (out / "summary.md").read_text()
    meta = json.loads((out / "meta.json").read_text())
    assert meta["backends"]["numba"]["counters"]["nodes_visited"] > 0


# ---------------------------------------------------------------- stored device output

@pytest.mark.skipif(not STORED, reason="no stored ncu output under tests/data/ncu/")
@pytest.mark.parametrize("raw", STORED, ids=[p.name for p in STORED])
def test_stored_ncu_output(raw, tmp_path):
    recs, meta, src = parse.load_raw(raw)
    frame = [r for r in recs if parse.is_frame_kernel(r["kernel"])]
    assert frame, "the frame kernel was profiled"
    for r in frame:
        k = tables.kernel_row(r, meta)
        assert k["duration_ms"] > 0 and k["registers_per_thread"] > 0
        assert k["fp32_flop"] > 0 and k["fp64_flop"] == 0  # single precision only, as in the thesis
        assert 0 < k["achieved_occupancy_pct"] <= 100
        st = [s for s in tables.stall_rows(r) if s["reason"] != "selected"]
        assert st and math.isclose(sum(s["share"] for s in st), 1.0)
        mix = tables.instruction_rows(r, src)
        assert mix and math.isclose(sum(m["share"] for m in mix), 1.0)
        assert {"float", "integer", "memory"} <= {m["group"] for m in mix}
    dst = tmp_path / "raw" / raw.name
    shutil.copytree(raw, dst)
    write_outputs(tmp_path)
    assert (tmp_path / "fig5_6_stalls.png").is_file() and f"## {raw.name}" in (tmp_path / "summary.md").read_text()


def test_instance_export_joins_by_id_and_keeps_plain_scalars():
    plain = _synthetic_csv([("render", 2.5e6)]).replace('"(FFMA: 10; IMAD: 30; SHF: 8; LDG: 9)"', '"57"')
    inst = plain.replace('"57"', '"57 (FFMA: 10; IMAD.SHL.U32: 30; SHF.R.U32: 8; LDG.E.128: 9)"')
    inst = inst.replace('"2,500,000"', '"2.5e+06 (0: 2.5e+06)"')
    (rec,) = parse.read_raw_csv(plain, inst)
    assert rec["metrics"]["gpu__time_duration.sum"] == 2.5e6
    assert parse._num("158 (0: 158)") == 158.0
    mix = {r["category"]: r["count"] for r in tables.instruction_rows(rec, None)}
    assert mix == {"fp32 fma": 10, "int shift": 38, "load global": 9}


def test_profile_backend_drives_ncu(tmp_path, monkeypatch):
    """The orchestration with a fake ncu: the target renders (numba stands in for a GPU backend),
    an unknown metric makes it retry with fewer, the raw CSV lands in raw/<backend>/."""
    csv_file = support.fake_ncu(tmp_path, monkeypatch, _synthetic_csv())
    raw = ncu.profile_backend("numba", "sphere", 32, 24, tmp_path / "raw" / "numba", warmup=1)
    calls = (tmp_path / "args.txt").read_text().splitlines()
    assert len(calls) == 1 and "--profile-from-start off" in calls[0] and "--clock-control none" in calls[0]
    assert "dram__bytes_read.sum" in calls[0] and "lts__t_bytes.sum" not in calls[0]  # filtered by query
    meta = json.loads((raw / "target.json").read_text())
    assert meta["backend"] == "numba" and meta["rays"] >= 32 * 24 and meta["ncu"]["version"].endswith("(fake)")
    assert (raw / "ncu_raw.csv").read_text().strip() == csv_file.read_text().strip()
    assert np.load(raw / "heat.npz")["heat"].shape == (24, 32)
    assert write_outputs(tmp_path)


@pytest.mark.parametrize("unit, factor", [
    ("nsecond", 1), ("usecond", 1e3), ("msecond", 1e6), ("byte", 1), ("Kbyte", 1e3), ("Mbyte", 1e6),
    ("Ghz", 1e9), ("cycle/second", 1), ("cycle/usecond", 1e6), ("Gbyte/second", 1e9), ("Kinst", 1e3),
    ("%", 1), ("register/thread", 1), ("", 1), ("inst", 1),
])
def test_units_scale_to_base(unit, factor):
    assert parse.unit_factor(unit) == factor


def test_auto_units_in_the_csv_are_undone():
    text = _synthetic_csv().replace('"ns"', '"msecond"').replace('"2,500,000"', '"2.50"')
    rec = parse.read_raw_csv(text)[0]
    assert math.isclose(tables.kernel_row(rec, {})["duration_ms"], 2.5)


def test_one_failing_backend_leaves_the_others(tmp_path, capsys):
    from rtbench import tracers
    if tracers.availability("embree") is not None:
        pytest.skip("embree unavailable")
    out = tmp_path / "p"
    rc = main(["profile", "--heatmap-only", "--scene", "sphere", "--backend", "numba,embree", "--width", "32",
               "--height", "24", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 1 and "embree" in err and "does not count" in err
    assert (out / "heat_numba.png").is_file() and not (out / "heat_embree.png").exists()


@pytest.mark.gpu
@pytest.mark.slow
def test_real_ncu_on_the_gpu(tmp_path):
    """On a GPU machine with ncu: a small real profile of cuda-thesis parses into every table."""
    from rtbench import tracers
    if tracers.availability("cuda-thesis") is not None:
        pytest.skip(f"cuda-thesis: {tracers.availability('cuda-thesis')}")
    try:
        prof.find_ncu()
    except RtbenchError as e:
        pytest.skip(str(e))
    rc = main(["profile", "--scene", "sphere", "--backend", "cuda-thesis", "--width", "128", "--height", "96",
               "--out", str(tmp_path), "--set", "full", "--timeout", "300"])
    assert rc == 0
    raw = tmp_path / "raw" / "cuda-thesis"
    recs, meta, src = parse.load_raw(raw)
    assert meta["profiler_range"] and meta["counting_launch_skipped"]
    assert [parse.short_name(r["kernel"]) for r in recs if parse.is_frame_kernel(r["kernel"])] == ["render"]
    for f in ("kernels.csv", "flops.csv", "stalls.csv", "instructions.csv", "bytes_per_ray.csv", "summary.md"):
        assert (tmp_path / f).is_file(), f


def test_runner_profile_kind_without_ncu_is_a_skip_not_a_failure(tmp_path, monkeypatch):
    from types import SimpleNamespace

    from rtbench import kinds
    from rtbench.core.errors import RtbenchError

    def no_ncu():
        raise RtbenchError("Nsight Compute (ncu) not found")

    monkeypatch.setattr(prof, "find_ncu", no_ncu)
    cell = SimpleNamespace(experiment="profile", backend="cuda-thesis", scene="cow", width=1024, height=768)
    out = kinds.get("profile").measure(SimpleNamespace(cell=cell, out=tmp_path))
    (row,) = out["profile"]
    assert row["status"].startswith("skipped: ") and "ncu" in row["status"]
    assert not (tmp_path / "profile").exists()



def test_every_text_file_names_its_encoding():
    """The device machine's locale is ASCII: text files rtbench reads or writes name UTF-8 (the
    profile summary's em dash once failed there with UnicodeEncodeError)."""
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    bad = []
    for d in ("src", "benchmarks"):
        for p in (root / d).rglob("*.py"):
            for n, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1):
                if re.search(r"\.(read|write)_text\(|\bopen\(.*[\"'](w|a\+|r)[\"']", line) and "encoding" not in line:
                    bad.append(f"{p.relative_to(root)}:{n}: {line.strip()}")
    assert not bad, "\n".join(bad)


def test_the_profiled_target_ships_in_the_package(tmp_path):
    """ncu runs ``python -m rtbench.profile.target``: a module of the installed package, so
    `rtbench profile` needs no checkout (benchmarks/ is not installed); it runs from any folder."""
    import importlib.util
    import subprocess
    import sys

    import rtbench

    spec = importlib.util.find_spec("rtbench.profile.target")
    assert Path(spec.origin).parent.parent == Path(rtbench.__file__).parent
    r = subprocess.run([sys.executable, "-m", "rtbench.profile.target", "--scene", "sphere", "--backend", "numba",
                        "--width", "16", "--height", "12", "--warmup", "1", "--meta", str(tmp_path / "t.json")],
                       cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "t.json").read_text())["rays"] >= 16 * 12
    r = subprocess.run([sys.executable, "-m", "rtbench.profile.target", "--scene", "no-such-model", "--backend",
                        "numba"], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert r.returncode != 0 and r.stderr.startswith("profile_target: error: ")
