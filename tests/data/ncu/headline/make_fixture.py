"""Writes this folder: a synthetic profile folder of the four headline frames (hand-made numbers of
the shape ncu writes on an H100, not a measurement), for tests/test_profile_roofline.py. Run from
the repository root: python tests/data/ncu/headline/make_fixture.py"""
import csv, io, json
from pathlib import Path

ROOT = Path("tests/data/ncu/headline")
IDS = ["ID", "Process ID", "Process Name", "Host Name", "Kernel Name", "Context", "Stream", "Block Size",
       "Grid Size", "Device", "CC"]
M = [  # name, unit
    ("device__attribute_display_name", ""), ("device__attribute_memory_clock_rate", ""),
    ("device__attribute_global_memory_bus_width", ""),
    ("gpu__time_duration.sum", "ns"), ("sm__cycles_elapsed.avg.per_second", "hz"),
    ("launch__registers_per_thread", "register/thread"),
    ("launch__occupancy_limit_registers", "block"), ("launch__occupancy_limit_warps", "block"),
    ("launch__occupancy_limit_shared_mem", "block"), ("launch__occupancy_limit_blocks", "block"),
    ("sm__warps_active.avg.pct_of_peak_sustained_active", "%"), ("sm__maximum_warps_per_active_cycle_pct", "%"),
    ("smsp__inst_executed.sum", "inst"), ("smsp__thread_inst_executed.sum", "inst"),
    ("smsp__thread_inst_executed_per_inst_executed.ratio", ""),
    ("smsp__sass_thread_inst_executed_op_fadd_pred_on.sum", "inst"),
    ("smsp__sass_thread_inst_executed_op_fmul_pred_on.sum", "inst"),
    ("smsp__sass_thread_inst_executed_op_ffma_pred_on.sum", "inst"),
    ("sm__sass_thread_inst_executed_op_ffma_pred_on.sum.peak_sustained", "inst/cycle"),
    ("dram__bytes.sum", "byte"), ("dram__bytes_read.sum", "byte"), ("dram__bytes_write.sum", "byte"),
    ("dram__bytes.sum.peak_sustained", "byte/cycle"), ("dram__cycles_elapsed.avg.per_second", "hz"),
    ("lts__t_bytes.sum", "byte"), ("lts__t_bytes.sum.peak_sustained", "byte/cycle"),
    ("lts__cycles_elapsed.avg.per_second", "hz"),
    ("smsp__pcsamp_warps_issue_stalled_long_scoreboard", "warp"), ("smsp__pcsamp_warps_issue_stalled_wait", "warp"),
    ("smsp__pcsamp_warps_issue_stalled_no_instruction", "warp"),
    ("smsp__pcsamp_warps_issue_stalled_branch_resolving", "warp"),
    ("smsp__pcsamp_warps_issue_stalled_selected", "warp"),
]
DEV = ["NVIDIA H100 80GB HBM3", "2,619,000", "5,120"]
PEAK = {"sm__sass_thread_inst_executed_op_ffma_pred_on.sum.peak_sustained": "16,896",
        "dram__bytes.sum.peak_sustained": "1,280", "dram__cycles_elapsed.avg.per_second": "2,618,489,617.78",
        "lts__t_bytes.sum.peak_sustained": "5,120", "lts__cycles_elapsed.avg.per_second": "1,709,206,784.82"}


def kernel(name, ns, regs, occ, tpi, fadd, fmul, ffma, dram, l2, stalls, peaks=True, dram_sum=True):
    v = dict(zip([m for m, _ in M[:3]], DEV))
    v.update({"gpu__time_duration.sum": f"{ns:,}", "sm__cycles_elapsed.avg.per_second": "1,755,000,000",
              "launch__registers_per_thread": str(regs), "launch__occupancy_limit_registers": str(65536 // (regs * 256)),
              "launch__occupancy_limit_warps": "8", "launch__occupancy_limit_shared_mem": "32",
              "launch__occupancy_limit_blocks": "32", "sm__warps_active.avg.pct_of_peak_sustained_active": f"{occ:.2f}",
              "sm__maximum_warps_per_active_cycle_pct": f"{min(100, 100 * 8 * (65536 // (regs * 256)) / 64):.2f}",
              "smsp__inst_executed.sum": f"{int(ffma * 4):,}", "smsp__thread_inst_executed.sum": f"{int(ffma * 4 * tpi):,}",
              "smsp__thread_inst_executed_per_inst_executed.ratio": f"{tpi:.2f}",
              "smsp__sass_thread_inst_executed_op_fadd_pred_on.sum": f"{fadd:,}",
              "smsp__sass_thread_inst_executed_op_fmul_pred_on.sum": f"{fmul:,}",
              "smsp__sass_thread_inst_executed_op_ffma_pred_on.sum": f"{ffma:,}",
              "dram__bytes.sum": f"{dram:,}" if dram_sum else "", "dram__bytes_read.sum": f"{int(dram * 0.8):,}",
              "dram__bytes_write.sum": f"{dram - int(dram * 0.8):,}", "lts__t_bytes.sum": f"{l2:,}"})
    if peaks:
        v.update(PEAK)
    else:
        v["lts__cycles_elapsed.avg.per_second"] = PEAK["lts__cycles_elapsed.avg.per_second"]
    for r, n in zip(("long_scoreboard", "wait", "no_instruction", "branch_resolving", "selected"), stalls):
        v[f"smsp__pcsamp_warps_issue_stalled_{r}"] = str(n)
    return name, v


def helper(name):
    return name, {"gpu__time_duration.sum": "2,048", "launch__registers_per_thread": "16",
                  **dict(zip([m for m, _ in M[:3]], DEV))}


FRAMES = {
    "cuda-ao16-bunny-floor-1920x1080": (
        {"scene": "stanford-bunny+floor", "width": 1920, "height": 1080, "rays": 6150000,
         "frame": "AO 16 spp, stanford-bunny+floor 1920x1080", "effects": "ao spp 16 depth 0 material diffuse,diffuse seed 0"},
        [helper("cupy_fill"), helper("gate"),
         kernel("effects_mega", 860_000, 64, 41.5, 21.7, 210_000_000, 260_000_000, 1_150_000_000,
                310_000_000, 2_900_000_000, (5200, 3100, 900, 700, 2400))]),
    "cuda-glass-cow-mirror-1024x768": (
        {"scene": "cow+floor", "width": 1024, "height": 768, "rays": 2900000,
         "frame": "glass cow on a mirror floor, depth 4, 1024x768",
         "effects": "reflection,refraction,shadows spp 1 depth 4 material glass,mirror seed 0"},
        [helper("gate"), kernel("effects_mega", 453_000, 96, 28.0, 12.4, 40_000_000, 52_000_000, 230_000_000,
                                42_000_000, 610_000_000, (1900, 1500, 600, 800, 900))]),
    "cuda-bunny-1920x1080": (
        {"scene": "stanford-bunny", "width": 1920, "height": 1080, "rays": 3300000,
         "frame": "stanford-bunny 1920x1080, primary + shadow"},
        [helper("gate"), kernel("render_mega", 167_000, 48, 55.0, 24.9, 60_000_000, 70_000_000, 330_000_000,
                                120_000_000, 820_000_000, (2100, 1700, 300, 350, 1500))]),
    "cuda-cow-1024x768": (  # no peaks, no dram__bytes.sum: the fallbacks
        {"scene": "cow", "width": 1024, "height": 768, "rays": 866288,
         "frame": "cow 1024x768, primary + shadow"},
        [helper("gate"), kernel("render_mega", 68_800, 40, 47.0, 19.8, 17_000_000, 20_000_000, 95_000_000,
                                2_600_000, 150_000_000, (700, 800, 200, 260, 600), peaks=False, dram_sum=False)]),
}

for name, (meta, kernels) in FRAMES.items():
    raw = ROOT / "raw" / name
    raw.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO()
    buf.write("==PROF== Connected to process 4242 (/usr/bin/python3.12)\n")
    w = csv.writer(buf, quoting=csv.QUOTE_ALL, lineterminator="\n")
    w.writerow(IDS + [m for m, _ in M])
    w.writerow([""] * len(IDS) + [u for _, u in M])
    for i, (k, v) in enumerate(kernels):
        w.writerow([str(i), "4242", "python3.12", "127.0.0.1", k, "1", "7", "(16, 16, 1)", "(120, 68, 1)", "0", "9.0"]
                   + [v.get(m, "") for m, _ in M])
    (raw / "ncu_raw.csv").write_text(buf.getvalue(), encoding="utf-8")
    meta = {"backend": "cuda", "backend_kind": "gpu", "builder": "binned", "profiled_frames": 1, "counters": {},
            "device": {"gpu": "NVIDIA H100 80GB HBM3", "sms": 132, "clock_mhz": 1980.0, "fp32_peak_gflops": 66908.16},
            "synthetic": "hand-made numbers of the shape ncu 2025 writes on an H100; not a measurement", **meta}
    (raw / "target.json").write_text(json.dumps(meta, indent=2), encoding="utf-8")
