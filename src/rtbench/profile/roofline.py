"""Where a frame stands against the hardware: its achieved FP32 FLOP/s and the bytes it moved at
DRAM and L2 (ncu), against the GPU's FP32, DRAM and L2 roofs; and the limits of its kernel as
ncu read them (registers, occupancy and what caps it, warp execution efficiency, stall reasons).

Two tidy tables, one row per profiled frame (a raw/<name>/ folder):

  roofline.csv  per frame and memory level (DRAM, L2): FP32 FLOP (add + mul + 2 fma), bytes,
                time, FLOP/s, arithmetic intensity (FLOP/byte), the roofs, the attainable FLOP/s
                at that intensity (min(peak FLOP/s, intensity x peak bandwidth)), the shares of
                peak bandwidth and of the attainable rate, the roof above it (bandwidth left of
                the ridge point, fp32 right of it), where each roof came from
  limits.csv    per frame: registers, achieved and theoretical occupancy and the occupancy
                limiter, threads active per warp instruction, the top stall reasons, FLOP/s
                and bandwidth against peak, bytes per ray

The roofs come from the same ncu run where it measured them: per-cycle peaks
(``*.sum.peak_sustained``) times the unit's clock while the kernel ran (with --clock-control
none, the clock it really had). Where a peak is missing: DRAM from the device attributes ncu
records (memory clock x 2 (double data rate) x bus width), FP32 from rtbench's own device facts
(SMs x FP32 lanes x 2 x clock), then PEAKS, a table keyed by GPU name (vendor datasheets).
"""

from __future__ import annotations

import math

from .parse import NAN, metric

# name -> (FP32 FLOP/s, DRAM bytes/s, L2 bytes/s or nan, source). Datasheet figures at boost clock.
PEAKS = {
    "NVIDIA H100 80GB HBM3": (66.9e12, 3.35e12, NAN, "NVIDIA H100 Tensor Core GPU datasheet (SXM5)"),
    "NVIDIA H100 PCIe": (51.2e12, 2.0e12, NAN, "NVIDIA H100 Tensor Core GPU datasheet (PCIe)"),
    "NVIDIA H200": (66.9e12, 4.8e12, NAN, "NVIDIA H200 Tensor Core GPU datasheet (SXM)"),
    "NVIDIA A100-SXM4-80GB": (19.5e12, 2.039e12, NAN, "NVIDIA A100 Tensor Core GPU datasheet (SXM4 80GB)"),
    "NVIDIA A100-SXM4-40GB": (19.5e12, 1.555e12, NAN, "NVIDIA A100 Tensor Core GPU datasheet (SXM4 40GB)"),
    "NVIDIA GeForce GTX 1060 6GB": (4.375e12, 192e9, NAN, "NVIDIA GeForce GTX 1060 specifications (the thesis's GPU)"),
}
LEVELS = (("DRAM", "dram_bytes", "peak_dram_bytes_per_s"), ("L2", "l2_bytes", "peak_l2_bytes_per_s"))


def _ok(x) -> bool:
    return isinstance(x, (int, float)) and not math.isnan(x) and x > 0


def _table_peaks(name: str):
    for k, v in PEAKS.items():
        if name and (name == k or name.startswith(k)):
            return v
    return None


def device_name(rec: dict, meta: dict) -> str:
    v = rec["metrics"].get("device__attribute_display_name")
    if isinstance(v, str) and v.strip():
        return v.strip()
    return str((meta.get("device") or {}).get("gpu") or "?")


def peaks(rec: dict, meta: dict) -> dict:
    """The roofs of one profiled kernel: FLOP/s and bytes/s with where each came from."""
    name = device_name(rec, meta)
    table = _table_peaks(name)
    out = {"gpu": name}
    sm_hz = metric(rec, "sm__cycles_elapsed.avg.per_second")
    ffma = metric(rec, "sm__sass_thread_inst_executed_op_ffma_pred_on.sum.peak_sustained")
    dev = meta.get("device") or {}
    if _ok(ffma) and _ok(sm_hz):
        out["peak_fp32_flop_per_s"], out["peak_fp32_source"] = 2 * ffma * sm_hz, "ncu: FFMA peak per cycle x 2 x SM clock"
    elif _ok(dev.get("fp32_peak_gflops")):
        out["peak_fp32_flop_per_s"], out["peak_fp32_source"] = dev["fp32_peak_gflops"] * 1e9, "rtbench device facts"
    elif table:
        out["peak_fp32_flop_per_s"], out["peak_fp32_source"] = table[0], table[3]
    else:
        out["peak_fp32_flop_per_s"], out["peak_fp32_source"] = NAN, "unknown"
    dram = metric(rec, "dram__bytes.sum.peak_sustained")
    dram_hz = metric(rec, "dram__cycles_elapsed.avg.per_second")
    mem_khz = metric(rec, "device__attribute_memory_clock_rate")
    bus = metric(rec, "device__attribute_global_memory_bus_width")
    if _ok(dram) and _ok(dram_hz):
        out["peak_dram_bytes_per_s"], out["peak_dram_source"] = dram * dram_hz, "ncu: DRAM peak bytes per cycle x DRAM clock"
    elif _ok(mem_khz) and _ok(bus):
        out["peak_dram_bytes_per_s"] = mem_khz * 1e3 * 2 * bus / 8
        out["peak_dram_source"] = "ncu device attributes: memory clock x 2 x bus width"
    elif table:
        out["peak_dram_bytes_per_s"], out["peak_dram_source"] = table[1], table[3]
    else:
        out["peak_dram_bytes_per_s"], out["peak_dram_source"] = NAN, "unknown"
    l2_hz = metric(rec, "lts__cycles_elapsed.avg.per_second")
    l2 = metric(rec, "lts__t_bytes.sum.peak_sustained")
    l2x = metric(rec, "derived__lts__lts2xbar_bytes.sum.peak_sustained")
    if _ok(l2) and _ok(l2_hz):
        out["peak_l2_bytes_per_s"], out["peak_l2_source"] = l2 * l2_hz, "ncu: L2 peak bytes per cycle x L2 clock"
    elif _ok(l2x) and _ok(l2_hz):
        out["peak_l2_bytes_per_s"], out["peak_l2_source"] = l2x * l2_hz, "ncu: L2-to-crossbar peak bytes per cycle x L2 clock"
    elif table and _ok(table[2]):
        out["peak_l2_bytes_per_s"], out["peak_l2_source"] = table[2], table[3]
    else:
        out["peak_l2_bytes_per_s"], out["peak_l2_source"] = NAN, "unknown"
    return out


def occupancy_limiter(rec: dict) -> str:
    """What caps the blocks per SM (ncu's launch__occupancy_limit_*: the smallest), ties joined."""
    lim = {k: metric(rec, f"launch__occupancy_limit_{k}") for k in ("registers", "warps", "shared_mem", "blocks", "barriers")}
    lim = {k: v for k, v in lim.items() if not math.isnan(v)}
    if not lim:
        return "n/a"
    low = min(lim.values())
    return "+".join(k for k, v in lim.items() if v == low)


def kernel_extras(rec: dict, meta: dict) -> dict:
    """Per-kernel columns of kernels.csv beyond the thesis's: warp execution efficiency, DRAM and
    L2 bytes, the roofs, the occupancy limiter."""
    inst = metric(rec, "smsp__inst_executed.sum")
    tinst = metric(rec, "smsp__thread_inst_executed.sum")
    tpi = metric(rec, "smsp__thread_inst_executed_per_inst_executed.ratio",
                 default=(tinst / inst if _ok(inst) and not math.isnan(tinst) else NAN))
    dram = metric(rec, "dram__bytes.sum")
    if math.isnan(dram):
        rd, wr = metric(rec, "dram__bytes_read.sum"), metric(rec, "dram__bytes_write.sum")
        dram = rd + (0.0 if math.isnan(wr) else wr) if not math.isnan(rd) else NAN
    return {
        "threads_per_warp_inst": tpi,
        "threads_per_warp_inst_pred_on": metric(rec, "smsp__thread_inst_executed_pred_on_per_inst_executed.ratio"),
        "warp_execution_efficiency_pct": 100 * tpi / 32,
        "occupancy_limiter": occupancy_limiter(rec),
        "dram_bytes": dram,
        **peaks(rec, meta),
    }


def roofline_rows(krows: list[dict], meta: dict) -> list[dict]:
    """One row per memory level over the frame's kernels (helpers left out): the frame's FP32
    FLOP and bytes over its kernel time, against the roofs of its longest kernel."""
    frame = [r for r in krows if r["frame_kernel"]] or krows
    ms = sum(r["duration_ms"] for r in frame if not math.isnan(r["duration_ms"]))
    if not frame or ms <= 0:
        return []
    main = max(frame, key=lambda r: r["duration_ms"] if not math.isnan(r["duration_ms"]) else -1)
    flop = sum(r["fp32_flop"] for r in frame)
    sec = ms / 1e3
    fps = flop / sec
    pf = main["peak_fp32_flop_per_s"]
    out = []
    for level, key, peak_key in LEVELS:
        vals = [r[key] for r in frame if not math.isnan(r[key])]
        if not vals:
            continue
        b = float(sum(vals))
        pb = main[peak_key]
        ai = flop / b if b > 0 else NAN
        attain = min(pf, ai * pb) if _ok(pf) and _ok(pb) and not math.isnan(ai) else NAN
        ridge = pf / pb if _ok(pf) and _ok(pb) else NAN
        out.append({
            "frame": meta.get("frame") or "", "gpu": main["gpu"], "level": level, "kernels": " ".join(r["kernel"] for r in frame),
            "duration_ms": ms, "rays": meta.get("rays", NAN), "fp32_flop": flop, "bytes": b,
            "flop_per_s": fps, "bytes_per_s": b / sec, "intensity_flop_per_byte": ai,
            "peak_fp32_flop_per_s": pf, "peak_bytes_per_s": pb, "ridge_flop_per_byte": ridge,
            "attainable_flop_per_s": attain, "pct_of_attainable": 100 * fps / attain if _ok(attain) else NAN,
            "pct_of_peak_fp32": 100 * fps / pf if _ok(pf) else NAN,
            "pct_of_peak_bandwidth": 100 * b / sec / pb if _ok(pb) else NAN,
            # the roof above the point: the bandwidth slope left of the ridge, the flat FP32 roof right of it
            "roof": ("n/a" if math.isnan(ridge) or math.isnan(ai) else "bandwidth" if ai < ridge else "fp32"),
            "peak_fp32_source": main["peak_fp32_source"], "peak_bytes_source": main[peak_key.replace("_bytes_per_s", "_source")],
        })
    return out


def limits_rows(tables: dict, totals: dict) -> list[dict]:
    """One row per profiled frame: what ncu says limits its frame kernel(s)."""
    k, roof = tables["kernels"], tables.get("roofline")
    out = []
    for name, t in totals.items():
        kb = k[(k["backend"] == name) & k["frame_kernel"]] if not k.empty else k
        if kb.empty:
            kb = k[k["backend"] == name]
        main = kb.loc[kb["duration_ms"].idxmax()] if not kb.empty else {}
        st = [r for r in t["stalls"] if r["reason"] != "selected"]
        row = {"backend": name, "frame": main.get("frame", "") if len(kb) else "",
               "kernels": " ".join(t["kernels"]), "duration_ms": t["duration_ms"], "rays": t["rays"],
               "grays_per_s": t["rays"] / (t["duration_ms"] * 1e6) if t["duration_ms"] > 0 else NAN,
               "registers_per_thread": t["registers_per_thread"],
               "achieved_occupancy_pct": t["achieved_occupancy_pct"],
               "theoretical_occupancy_pct": t["theoretical_occupancy_pct"],
               "occupancy_limiter": main.get("occupancy_limiter", "n/a") if len(kb) else "n/a",
               "threads_per_warp_inst": main.get("threads_per_warp_inst", NAN) if len(kb) else NAN,
               "warp_execution_efficiency_pct": main.get("warp_execution_efficiency_pct", NAN) if len(kb) else NAN,
               "fp32_gflops": t["fp32_gflops"]}
        for i in range(3):
            r = st[i] if i < len(st) else None
            row[f"stall_{i + 1}"] = f"{r['reason']} ({r['thesis_name']})" if r else ""
            row[f"stall_{i + 1}_share"] = r["share"] if r else NAN
        if roof is not None and not roof.empty:
            for _, r in roof[roof["backend"] == name].iterrows():
                lv = r["level"].lower()
                row["pct_of_peak_fp32"] = r["pct_of_peak_fp32"]
                row[f"{lv}_gbytes_per_s"] = r["bytes_per_s"] / 1e9
                row[f"{lv}_pct_of_peak_bandwidth"] = r["pct_of_peak_bandwidth"]
                row[f"{lv}_bytes_per_ray"] = r["bytes"] / t["rays"] if _ok(t["rays"]) else NAN
                row[f"{lv}_intensity_flop_per_byte"] = r["intensity_flop_per_byte"]
                row[f"{lv}_roof"] = r["roof"]
        out.append(row)
    return out

