"""Writes this folder: a synthetic memory-bound sweep (three sizes of the bunny grid, hand-made
numbers of the shape `gpu_roofline.py --sweep` writes on an H100, not a measurement), for
tests/test_profile_membound.py. Run from the repository root:
python tests/data/ncu/membound/make_fixture.py"""
import csv, io, json
from pathlib import Path

from rtbench.profile.membound import METRICS

ROOT = Path("tests/data/ncu/membound")
IDS = ["ID", "Process ID", "Process Name", "Host Name", "Kernel Name", "Context", "Stream", "Block Size",
       "Grid Size", "Device", "CC"]
UNITS = {"gpu__time_duration.sum": "ns", "lts__t_sector_hit_rate.pct": "%", "l1tex__t_sector_hit_rate.pct": "%",
         "dram__throughput.avg.pct_of_peak_sustained_elapsed": "%", "dram__bytes.sum": "byte",
         "dram__bytes_read.sum": "byte", "dram__bytes_write.sum": "byte", "dram__bytes.sum.peak_sustained": "byte/cycle",
         "dram__cycles_elapsed.avg.per_second": "hz", "lts__t_bytes.sum": "byte", "device__attribute_l2_cache_size": "",
         "device__attribute_display_name": ""}
# n copies, triangles, BVH bytes, kernel ns, L2 hit %, L1 hit %, DRAM bytes, DRAM % of peak, warm-up frame ms
SIZES = [(1, 69451, 2653790, 191_000, 95.5, 92.3, 3_700_000, 0.6, [0.31, 0.19]),
         (12, 10000944, 385197000, 294_000, 71.0, 80.1, 260_000_000, 26.4, [0.41, 0.29]),
         (47, 153417259, 5907390000, 314_000, 48.2, 70.5, 610_000_000, 58.0, [0.52, 0.31])]

for n, tris, bvh, ns, l2, l1, dram, pct, warm in SIZES:
    name = f"cuda-bunny-grid-{n}x{n}-1920x1080"
    raw = ROOT / "raw" / name
    raw.mkdir(parents=True, exist_ok=True)
    v = {"gpu__time_duration.sum": f"{ns:,}", "lts__t_sector_hit_rate.pct": f"{l2:.2f}",
         "l1tex__t_sector_hit_rate.pct": f"{l1:.2f}", "dram__throughput.avg.pct_of_peak_sustained_elapsed": f"{pct:.2f}",
         "dram__bytes.sum": f"{dram:,}", "dram__bytes_read.sum": f"{int(dram * 0.9):,}",
         "dram__bytes_write.sum": f"{dram - int(dram * 0.9):,}", "dram__bytes.sum.peak_sustained": "1,280",
         "dram__cycles_elapsed.avg.per_second": "2,618,489,617.78", "lts__t_bytes.sum": f"{dram * 5:,}",
         "device__attribute_l2_cache_size": "52,428,800", "device__attribute_display_name": "NVIDIA H100 80GB HBM3"}
    buf = io.StringIO()
    buf.write("==PROF== Connected to process 4242 (/usr/bin/python3.12)\n")
    w = csv.writer(buf, quoting=csv.QUOTE_ALL, lineterminator="\n")
    w.writerow(IDS + METRICS)
    w.writerow([""] * len(IDS) + [UNITS[m] for m in METRICS])
    w.writerow(["0", "4242", "python3.12", "127.0.0.1", "gate", "1", "7", "(1, 1, 1)", "(1, 1, 1)", "0", "9.0"]
               + ["2,048" if m == "gpu__time_duration.sum" else "" for m in METRICS])
    w.writerow(["1", "4242", "python3.12", "127.0.0.1", "render_mega", "1", "7", "(256, 1, 1)", "(8100, 1, 1)", "0",
                "9.0"] + [v[m] for m in METRICS])
    (raw / "ncu_raw.csv").write_text(buf.getvalue(), encoding="utf-8")
    meta = {"scene": f"grid:stanford-bunny:{n}x{n}", "triangles": tris, "backend": "cuda", "backend_kind": "gpu",
            "width": 1920, "height": 1080, "builder": "lbvh", "frame": f"grid:stanford-bunny:{n}x{n} 1920x1080",
            "profiled_frames": 1, "rays": 3_300_000, "counters": {}, "warmup_frame_ms": warm,
            "bvh_stats": {"bytes": bvh}, "device": {"gpu": "NVIDIA H100 80GB HBM3", "l2_bytes": 52428800},
            "synthetic": "hand-made numbers of the shape ncu 2025 writes on an H100; not a measurement"}
    (raw / "target.json").write_text(json.dumps(meta, indent=2), encoding="utf-8")
