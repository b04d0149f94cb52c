"""The tidy tables of a profile folder, one row per (backend, kernel, item): kernels, flops,
stalls, instructions, bytes_per_ray; per profiled frame its roofline and limits (rtbench.profile.roofline);
and the per-backend frame totals the plots and the summary show. "backend" is the raw/ folder's
name: a backend's, or a frame's where one backend profiles several (target.json 'frame' names it).
A pure function of raw/ (build_tables), so a profile captured on a GPU machine is re-parsed anywhere."""

from __future__ import annotations

import math
import os
import re
from pathlib import Path

from .parse import _OP_GROUPS, NAN, classify_opcode, is_frame_kernel, load_raw, metric, parse_instances, short_name
from .roofline import kernel_extras, limits_rows, roofline_rows

# Warp stall reasons, and the names the thesis's Nsight (Pascal era) gave them.
THESIS_STALL = {
    "long_scoreboard": "memory dependency",
    "wait": "execution dependency",
    "short_scoreboard": "execution dependency",
    "no_instruction": "instruction fetch",
    "imc_miss": "constant memory dependency",
    "barrier": "synchronization",
    "membar": "synchronization",
    "lg_throttle": "memory throttle",
    "drain": "memory throttle",
    "mio_throttle": "pipe busy",
    "math_pipe_throttle": "pipe busy",
    "tex_throttle": "texture",
    "not_selected": "not selected",
    "selected": "issued (not a stall)",
    "branch_resolving": "other",
    "dispatch_stall": "other",
    "misc": "other",
    "sleeping": "other",
}
# Families of stall metrics, best first: PC sampling counts, then the per-issue ratios.
_STALL_FAMILIES = [
    ("pcsamp", re.compile(r"^smsp__pcsamp_warps_issue_stalled_([a-z_]+?)(?:\.\w+)?$")),
    ("per_issue_active", re.compile(r"^smsp__average_warps?_issue_stalled_([a-z_]+?)_per_issue_active(?:\.\w+)?$")),
    ("warp_latency", re.compile(r"^smsp__average_warp_latency_issue_stalled_([a-z_]+?)(?:\.\w+)?$")),
    ("per_warp_active", re.compile(r"^smsp__warp_issue_stalled_([a-z_]+?)_per_warp_active(?:\.\w+)?$")),
    ("cumulative", re.compile(r"^smsp__warps_issue_stalled_([a-z_]+?)(?:\.\w+)?$")),
]

PRECISION = {"f": "fp32", "d": "fp64", "h": "fp16"}


def _div(a, b) -> float:
    """a / b, nan when b is 0 or missing."""
    try:
        return a / b if b and not math.isnan(b) else NAN
    except TypeError:
        return NAN


def _group_of(cat: str) -> str:
    for c, g, _ in _OP_GROUPS:
        if c == cat:
            return g
    return "other"


def kernel_row(rec: dict, meta: dict) -> dict:
    dev = meta.get("device") or {}
    ms = metric(rec, "gpu__time_duration.sum") / 1e6  # base unit ns
    fl = {p: metric(rec, f"smsp__sass_thread_inst_executed_op_{c}add_pred_on.sum", default=0.0)
          + metric(rec, f"smsp__sass_thread_inst_executed_op_{c}mul_pred_on.sum", default=0.0)
          + 2 * metric(rec, f"smsp__sass_thread_inst_executed_op_{c}fma_pred_on.sum", default=0.0)
          for c, p in PRECISION.items()}
    clock_hz = metric(rec, "sm__cycles_elapsed.avg.per_second")
    peak = dev.get("fp32_peak_gflops", NAN)
    peak_here = NAN
    if dev.get("sms") and dev.get("clock_mhz") and not math.isnan(clock_hz):
        lanes = peak / (2 * dev["sms"] * dev["clock_mhz"] * 1e-3)
        peak_here = 2 * lanes * dev["sms"] * clock_hz / 1e9
    gflops = _div(fl["fp32"], ms * 1e6)  # FLOP / ns = GFLOP/s
    return {
        "kernel": short_name(rec["kernel"]),
        "id": rec["id"],
        "frame_kernel": is_frame_kernel(rec["kernel"]),
        "block": rec["block"],
        "grid": rec["grid"],
        "duration_ms": ms,
        "registers_per_thread": metric(rec, "launch__registers_per_thread"),
        "achieved_occupancy_pct": metric(rec, "sm__warps_active.avg.pct_of_peak_sustained_active"),
        "theoretical_occupancy_pct": metric(rec, "sm__maximum_warps_per_active_cycle_pct"),
        "sm_clock_mhz": clock_hz / 1e6,
        "ipc": metric(rec, "sm__inst_executed.avg.per_cycle_active"),
        "sm_throughput_pct": metric(rec, "sm__throughput.avg.pct_of_peak_sustained_elapsed"),
        "memory_throughput_pct": metric(rec, "gpu__compute_memory_throughput.avg.pct_of_peak_sustained_elapsed"),
        "dram_throughput_pct": metric(rec, "dram__throughput.avg.pct_of_peak_sustained_elapsed"),
        "l1_hit_pct": metric(rec, "l1tex__t_sector_hit_rate.pct"),
        "l2_hit_pct": metric(rec, "lts__t_sector_hit_rate.pct"),
        "fp32_flop": fl["fp32"],
        "fp64_flop": fl["fp64"],
        "fp16_flop": fl["fp16"],
        "fp32_gflops": gflops,
        "fp32_peak_gflops": peak,
        "fp32_peak_gflops_at_clock": peak_here,
        "fp32_pct_of_peak": 100 * _div(gflops, peak),
        "inst_executed": metric(rec, "smsp__inst_executed.sum"),
        "thread_inst_executed": metric(rec, "smsp__thread_inst_executed.sum"),
        "dram_read_bytes": metric(rec, "dram__bytes_read.sum"),
        "l2_read_bytes": 32 * metric(rec, "lts__t_sectors_srcunit_tex_op_read.sum"),
        "l2_bytes": metric(rec, "lts__t_bytes.sum"),
        "l1_bytes": metric(rec, "l1tex__t_bytes.sum"),
        "l1_global_load_bytes": 32 * metric(rec, "l1tex__t_sectors_pipe_lsu_mem_global_op_ld.sum"),
        "l1_local_load_bytes": 32 * metric(rec, "l1tex__t_sectors_pipe_lsu_mem_local_op_ld.sum"),
        "l1_texture_bytes": 32 * metric(rec, "l1tex__t_sectors_pipe_tex_mem_texture.sum"),
        "global_sectors_per_request": _div(metric(rec, "l1tex__t_sectors_pipe_lsu_mem_global_op_ld.sum"),
                                           metric(rec, "l1tex__t_requests_pipe_lsu_mem_global_op_ld.sum")),
        **kernel_extras(rec, meta),
    }


def flop_rows(rec: dict) -> list[dict]:
    rows = []
    for c, p in PRECISION.items():
        for kind in ("add", "mul", "fma"):
            n = metric(rec, f"smsp__sass_thread_inst_executed_op_{c}{kind}_pred_on.sum", default=NAN)
            if math.isnan(n):
                continue
            rows.append({"kernel": short_name(rec["kernel"]), "precision": p, "kind": kind,
                         "instructions": n, "flop": n * (2 if kind == "fma" else 1)})
    tot = sum(r["flop"] for r in rows)
    for r in rows:
        r["share"] = r["flop"] / tot if tot else 0.0
    return rows


def stall_rows(rec: dict) -> list[dict]:
    """Warp stall reasons of one kernel from the best metric family present, as shares of all
    stalled samples ('selected', a warp issuing, is kept but is no stall and has no share)."""
    for family, rx in _STALL_FAMILIES:
        vals = {}
        for name, v in rec["metrics"].items():
            m = rx.match(name)
            if not m or not isinstance(v, float) or math.isnan(v):
                continue
            reason = m.group(1)
            if reason.endswith("_not_issued") or reason in ("sample_count",):
                continue
            vals[reason] = vals.get(reason, 0.0) + v
        if sum(vals.values()) > 0:
            stalled = sum(v for r, v in vals.items() if r != "selected")
            return [{"kernel": short_name(rec["kernel"]), "reason": r, "thesis_name": THESIS_STALL.get(r, "other"),
                     "value": v, "share": (v / stalled if stalled and r != "selected" else NAN), "family": family}
                    for r, v in sorted(vals.items(), key=lambda kv: -kv[1])]
    return []


def instruction_rows(rec: dict, source: dict | None) -> list[dict]:
    """The instruction mix of one kernel: from the SASS source page when there is one, else from
    the per-opcode instanced metric, else from ncu's coarse instruction classes."""
    name = short_name(rec["kernel"])
    counts, how = {}, None
    if source:
        for k, d in source.items():
            if short_name(k) == name or k == rec["kernel"]:
                counts, how = dict(d), "sass source (thread instructions)"
                break
    if not counts:
        for mname in ("sass__inst_executed_per_opcode_with_modifier_all", "sass__thread_inst_executed_per_opcode",
                      "sass__inst_executed_per_opcode"):
            inst = parse_instances(rec.get("instances", {}).get(mname) or rec["metrics"].get(mname))
            if inst:
                for op, n in inst.items():
                    cat, _ = classify_opcode(op)
                    counts[cat] = counts.get(cat, 0.0) + n
                how = mname
                break
    if not counts:
        for c in ("fp32", "fp64", "fp16", "integer", "bit", "conversion", "control", "memory", "misc",
                  "inter_thread_communication", "uniform"):
            n = metric(rec, f"smsp__sass_thread_inst_executed_op_{c}_pred_on.sum")
            if not math.isnan(n):
                counts[c] = n
        how = "ncu instruction classes"
    tot = sum(counts.values())
    return [{"kernel": name, "category": c, "group": _group_of(c), "count": n, "share": n / tot if tot else 0.0,
             "source": how} for c, n in sorted(counts.items(), key=lambda kv: -kv[1])]


def bytes_rows(krows: list[dict], meta: dict) -> list[dict]:
    """Bytes fetched per ray at each level, per frame kernel and, with several, over the frame
    ('(frame)'); and per BVH fetch (a node visited or a triangle tested), the measure of chapter
    6's padded-float4 complaint."""
    frame = [r for r in krows if r["frame_kernel"]] or krows
    rays = meta.get("rays") or 0
    c = meta.get("counters") or {}
    fetches = (c.get("nodes_visited") or 0) + (c.get("tris_tested") or 0)
    levels = [("DRAM read", "dram_read_bytes"), ("L2 read (from L1)", "l2_read_bytes"),
              ("L1 global loads", "l1_global_load_bytes"), ("L1 texture", "l1_texture_bytes"),
              ("L1 local loads (stack)", "l1_local_load_bytes"), ("L1 all", "l1_bytes")]
    groups = [(r["kernel"], [r]) for r in frame] + ([("(frame)", frame)] if len(frame) > 1 else [])
    out = []
    for kernel, rows in groups:
        for level, key in levels:
            vals = [r[key] for r in rows if not math.isnan(r[key])]
            if not vals:
                continue
            b = sum(vals)
            out.append({"kernel": kernel, "level": level, "bytes": b, "rays": rays,
                        "bytes_per_ray": _div(b, rays), "bvh_fetches": fetches, "bytes_per_fetch": _div(b, fetches)})
    return out


def build_tables(profile_dir) -> dict:
    """Tidy DataFrames from every ``raw/<backend>/`` holding an ncu CSV:
    {'kernels', 'flops', 'stalls', 'instructions', 'bytes_per_ray', 'roofline', 'limits'}."""
    import pandas as pd

    tables = {k: [] for k in ("kernels", "flops", "stalls", "instructions", "bytes_per_ray", "roofline")}
    for raw in sorted(Path(profile_dir, "raw").glob("*/ncu_raw.csv")):
        backend = raw.parent.name
        recs, meta, src = load_raw(raw.parent)
        krows = [kernel_row(r, meta) for r in recs]
        for r in krows:
            r["rays"] = meta.get("rays", NAN)
        tagged = {
            "kernels": krows,
            "flops": [r for rec in recs for r in flop_rows(rec)],
            "stalls": [r for rec in recs for r in stall_rows(rec)],
            "instructions": [r for rec in recs for r in instruction_rows(rec, src)],
            "bytes_per_ray": bytes_rows(krows, meta),
            "roofline": roofline_rows(krows, {**meta, "frame": meta.get("frame") or backend}),
        }
        for k, rows in tagged.items():
            tables[k] += [{"backend": backend, "scene": meta.get("scene"), "width": meta.get("width"),
                           "height": meta.get("height"), "frame": meta.get("frame") or backend, **r} for r in rows]
    out = {k: pd.DataFrame(v) for k, v in tables.items()}
    out["limits"] = pd.DataFrame(limits_rows(out, frame_totals(out)))
    return out


def frame_totals(tables: dict) -> dict:
    """Per backend, sums over the frame kernels (cupy helpers left out): FLOPs, time, GFLOP/s,
    stall shares, instruction shares. What the plots and summary show."""
    out = {}
    k = tables["kernels"]
    if k.empty:
        return out
    for backend, kb in k.groupby("backend", sort=False):
        fk = kb[kb["frame_kernel"]] if kb["frame_kernel"].any() else kb
        names = set(fk["kernel"])
        ms = fk["duration_ms"].sum()
        w = fk["duration_ms"] / ms if ms > 0 else None

        def wavg(col):
            if w is None or fk[col].isna().all():
                return NAN
            return float((fk[col].fillna(0) * w).sum())

        t = {"kernels": sorted(names), "duration_ms": float(ms), "rays": float(fk["rays"].iloc[0]),
             "fp32_flop": float(fk["fp32_flop"].sum()), "fp64_flop": float(fk["fp64_flop"].sum()),
             "fp32_peak_gflops": float(fk["fp32_peak_gflops"].iloc[0]),
             "registers_per_thread": float(fk["registers_per_thread"].max())}
        t["fp32_gflops"] = t["fp32_flop"] / (ms * 1e6) if ms > 0 else NAN
        t["fp32_pct_of_peak"] = 100 * t["fp32_gflops"] / t["fp32_peak_gflops"] if t["fp32_peak_gflops"] else NAN
        for col in ("achieved_occupancy_pct", "theoretical_occupancy_pct", "memory_throughput_pct",
                    "dram_throughput_pct", "sm_throughput_pct", "l1_hit_pct", "l2_hit_pct", "ipc",
                    "global_sectors_per_request"):
            t[col] = wavg(col)
        for name in ("flops", "stalls", "instructions"):
            d = tables[name]
            d = d[(d["backend"] == backend) & d["kernel"].isin(names)] if not d.empty else d
            key, val = {"flops": (["precision", "kind"], "flop"), "stalls": (["reason", "thesis_name"], "value"),
                        "instructions": (["category", "group"], "count")}[name]
            if d.empty:
                t[name] = []
                continue
            g = d.groupby(key, sort=False)[val].sum().reset_index()
            base = g[g["reason"] != "selected"][val].sum() if name == "stalls" else g[val].sum()
            g["share"] = g[val] / base if base else 0.0
            if name == "stalls":
                g.loc[g["reason"] == "selected", "share"] = NAN
            t[name] = g.sort_values(val, ascending=False).to_dict("records")
        b = tables["bytes_per_ray"]
        if not b.empty:
            b = b[b["backend"] == backend]
            b = b[b["kernel"] == "(frame)"] if (b["kernel"] == "(frame)").any() else b
        t["bytes_per_ray"] = b.to_dict("records") if not b.empty else []
        r = tables.get("roofline")
        t["roofline"] = r[r["backend"] == backend].to_dict("records") if r is not None and not r.empty else []
        t["frame"] = str(fk["frame"].iloc[0]) if "frame" in fk else backend
        lim = tables.get("limits")
        t["limits"] = lim[lim["backend"] == backend].to_dict("records") if lim is not None and not lim.empty else []
        out[backend] = t
    return out


def write_tables(profile_dir) -> dict:
    """Builds the tidy tables from raw/ and writes them as CSV (atomically); returns them."""
    tables = build_tables(profile_dir)
    for name, df in tables.items():
        path = Path(profile_dir) / f"{name}.csv"
        if df.empty:
            path.unlink(missing_ok=True)
            continue
        tmp = path.with_suffix(".csv.tmp")
        df.to_csv(tmp, index=False)
        os.replace(tmp, path)
    return tables


