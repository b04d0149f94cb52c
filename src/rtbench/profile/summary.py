"""The written summary of a profile folder (summary.md: what the thesis found beside what this
profile finds), every figure in it from the frame totals (rtbench.profile.tables)."""

from __future__ import annotations

import math

from .parse import NAN
from .tables import _div


THESIS_FINDINGS = (
    "The thesis (section 5.3, GTX 1060, Nsight): the kernel used only single-precision operations "
    "and reached far below the 4,375 GFLOP/s peak (Figure 5.5); warps stalled most on memory "
    "dependency and second most on execution dependency (Figure 5.6); floating-point instructions "
    "were a small share while integer shifts and integer adds were large, attributed to the "
    "compiler (Figure 5.7); and float3 data padded to float4 was read anyway (chapter 6)."
)


def _pct(x) -> str:
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{100 * x:.1f}%"


def _fmt(x, spec=".1f") -> str:
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


def _share(rows, pred) -> float:
    return sum(r["share"] for r in rows if pred(r) and not math.isnan(r["share"]))


def summary_markdown(totals: dict, heat: dict | None = None, meta: dict | None = None) -> str:
    """The profile in words, every figure from the tables: ours beside the thesis's findings."""
    heat = heat or {}
    meta = meta or {}
    out = ["# Profile: what the GPU spends its frame on (cf. thesis section 5.3)", "", THESIS_FINDINGS, ""]
    for backend, t in totals.items():
        m = meta.get(backend, {})
        dev = (m.get("device") or {}).get("gpu", "?")
        out += [f"## {backend}", "",
                f"{m.get('scene', '?')} at {m.get('width', '?')}x{m.get('height', '?')} on {dev}; "
                f"kernel(s) {', '.join(t['kernels'])}: {_fmt(t['duration_ms'], '.3f')} ms under ncu, "
                f"{int(t['rays']) if not math.isnan(t['rays']) else '?'} rays (primary + shadow); "
                f"ncu {((m.get('ncu') or {}).get('version') or '?')}.", ""]
        # Figure 5.5
        fp64 = t["fp64_flop"]
        out.append(f"- **FLOPs (Fig. 5.5).** {t['fp32_flop']:.3g} FP32 FLOP and {fp64:.3g} FP64 FLOP per frame"
                   + (" (single precision only, as in the thesis)" if fp64 == 0 else " (the thesis had none in FP64)")
                   + f"; {_fmt(t['fp32_gflops'], '.0f')} GFLOP/s = {_fmt(t['fp32_pct_of_peak'], '.2f')}% of the "
                   f"{_fmt(t['fp32_peak_gflops'], '.0f')} GFLOP/s FP32 peak.")
        kinds = ", ".join(f"{r['precision']} {r['kind']} {_pct(r['share'])}" for r in t["flops"] if r["flop"] > 0)
        if kinds:
            out.append(f"  FLOPs by kind: {kinds}.")
        # Figure 5.6
        st = [r for r in t["stalls"] if r["reason"] != "selected"]
        if st:
            first, second = st[0], st[1] if len(st) > 1 else None
            mem = _share(st, lambda r: r["thesis_name"] == "memory dependency")
            exe = _share(st, lambda r: r["thesis_name"] == "execution dependency")
            order = sorted({r["thesis_name"] for r in st},
                           key=lambda n: -_share(st, lambda r, n=n: r["thesis_name"] == n))
            agree = order[:2] == ["memory dependency", "execution dependency"]
            out.append(f"- **Stalls (Fig. 5.6).** Top reasons: {first['reason']} ({first['thesis_name']}) "
                       f"{_pct(first['share'])}" + (f", then {second['reason']} ({second['thesis_name']}) "
                                                    f"{_pct(second['share'])}" if second else "")
                       + f". In the thesis's terms: memory dependency {_pct(mem)}, execution dependency "
                       f"{_pct(exe)} (wait + short scoreboard); ranking {' > '.join(order[:3])} — "
                       + ("the thesis's order holds." if agree else "this differs from the thesis's order "
                          "(memory dependency, then execution dependency)."))
        ins = t["instructions"]
        if ins:
            fp = _share(ins, lambda r: r["group"] == "float")
            sh = _share(ins, lambda r: r["category"] in ("int shift", "int shift+add (LEA)"))
            ia = _share(ins, lambda r: r["category"] == "int add")
            im = _share(ins, lambda r: r["category"] == "int mul/mad")
            integer = _share(ins, lambda r: r["group"] == "integer")
            arith = _div(fp, fp + integer)
            top3 = ", ".join(f"{r['category']} {_pct(r['share'])}" for r in ins[:3])
            out.append(f"- **Instruction mix (Fig. 5.7).** Floating point {_pct(fp)} of executed instructions, "
                       f"integer {_pct(integer)} (shifts incl. LEA {_pct(sh)}, adds {_pct(ia)}, mul/mad "
                       f"{_pct(im)}); of the arithmetic (float + integer) FP is {_pct(arith)}; largest: {top3}. "
                       + ("As in the thesis, FP is the smaller part." if fp < integer else
                          "Unlike the thesis, FP outweighs integer work."))
        by = {r["level"]: r for r in t["bytes_per_ray"]}
        if by:
            parts = [f"{lv} {_fmt(r['bytes_per_ray'], '.0f')} B" for lv, r in by.items() if lv != "L1 all"]
            fetch = next((r for lv, r in by.items() if lv in ("L1 global loads", "L1 texture") and r["bytes"] > 0), None)
            spr = t.get("global_sectors_per_request", NAN)
            out.append("- **Bytes per ray (chapter 6).** " + ", ".join(parts) + "."
                       + (f" Per BVH fetch (node visited or triangle tested) {_fmt(fetch['bytes_per_fetch'], '.1f')} B "
                          f"at {fetch['level']}." if fetch and not math.isnan(fetch["bytes_per_fetch"]) else "")
                       + (f" {_fmt(spr, '.1f')} 32-B sectors per warp-wide global load request." if not math.isnan(spr) else "")
                       # what the backend declared its layout reads (Backend.memory_note), as recorded
                       + (f" Layout: {m['memory_note']}." if m.get("memory_note") else ""))
        lim = next((r for r in t.get("limits", []) if r.get("backend") == backend), None)
        if lim:
            st = ", ".join(f"{lim[f'stall_{i}']} {_pct(lim[f'stall_{i}_share'])}" for i in (1, 2, 3) if lim.get(f"stall_{i}"))
            out.append(f"- **Limits (ncu).** {_fmt(lim['registers_per_thread'], '.0f')} registers per thread; occupancy "
                       f"{_fmt(lim['achieved_occupancy_pct'])}% achieved of {_fmt(lim['theoretical_occupancy_pct'])}% "
                       f"theoretical, capped by {lim['occupancy_limiter']}; {_fmt(lim['threads_per_warp_inst'])} of 32 "
                       f"threads active per warp instruction (warp execution efficiency "
                       f"{_fmt(lim['warp_execution_efficiency_pct'])}%)" + (f"; stalls: {st}." if st else "."))
        for r in t.get("roofline", []):
            out.append(f"- **Roofline, {r['level']}.** {_fmt(r['flop_per_s'] / 1e9, '.0f')} GFLOP/s at "
                       f"{_fmt(r['intensity_flop_per_byte'], '.2f')} FLOP/byte ({r['bytes']:.3g} B moved, "
                       f"{_fmt(r['bytes_per_s'] / 1e9, '.1f')} GB/s = {_fmt(r['pct_of_peak_bandwidth'], '.2f')}% of "
                       f"{_fmt(r['peak_bytes_per_s'] / 1e12, '.2f')} TB/s); {_fmt(r['pct_of_attainable'], '.2f')}% of the "
                       f"{r['roof']} roof above it ({_fmt(r['attainable_flop_per_s'] / 1e12, '.2f')} TFLOP/s). "
                       f"Roofs: {r['peak_fp32_source']}; {r['peak_bytes_source']}.")
        out.append(f"- **Occupancy and memory.** achieved occupancy {_fmt(t['achieved_occupancy_pct'])}% "
                   f"(theoretical {_fmt(t['theoretical_occupancy_pct'])}%), {_fmt(t['registers_per_thread'], '.0f')} "
                   f"registers per thread, memory throughput {_fmt(t['memory_throughput_pct'])}% of peak "
                   f"(DRAM {_fmt(t['dram_throughput_pct'])}%), L1 hit {_fmt(t['l1_hit_pct'])}%, "
                   f"L2 hit {_fmt(t['l2_hit_pct'])}%, IPC {_fmt(t['ipc'], '.2f')}.")
        out.append("")
    if heat:
        out += ["## BVH cost heat maps", ""]
        for backend, h in heat.items():
            out.append(f"- {backend}: mean {h['mean']:.1f}, p99 {h['p99']:.0f}, max {h['max']:.0f} nodes + "
                       f"triangles per pixel ({h['file']}).")
        out.append("")
    return "\n".join(out)


def heat_stats(heat) -> dict:
    import numpy as np

    h = np.asarray(heat, dtype=np.float64)
    return {"mean": float(h.mean()), "p99": float(np.percentile(h, 99)), "max": float(h.max())}
