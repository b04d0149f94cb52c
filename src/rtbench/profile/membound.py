"""Where frames turn memory-bound: one ncu-profiled frame per scene size (the bunny grid from one
copy to 10^8 triangles), its L2 hit rate and DRAM throughput against triangles, the L2 size marked.

Made by ``python benchmarks/gpu_roofline.py --sweep`` (a few metrics a frame, no section set), from
its folder's raw/<frame>/ncu_raw.csv and target.json alone::

    DIR/raw/<frame>/     ncu's raw page, target.json (scene, triangles, BVH bytes, device, L2 size)
    DIR/memory_bound.csv one row a frame: triangles, BVH bytes, L2 and L1 hit %, DRAM GB/s and %
                         of peak, the kernel's time under ncu and the unprofiled frame's
    DIR/memory_bound.png L2 hit % (left) and DRAM % of peak (right) against triangles; the dotted
                         line: where the BVH's bytes pass the L2 size

The big-scenes kind shows RUN/memory-bound/ (rtbench.kinds.big_scenes).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

from ..core.errors import RtbenchError
from .parse import NAN, is_frame_kernel, metric, read_raw_csv, read_raw_file, short_name

# What the sweep asks ncu for: enough for the table, few enough that one frame takes seconds.
METRICS = [
    "gpu__time_duration.sum",
    "lts__t_sector_hit_rate.pct",
    "l1tex__t_sector_hit_rate.pct",
    "dram__throughput.avg.pct_of_peak_sustained_elapsed",
    "dram__bytes.sum",
    "dram__bytes_read.sum",
    "dram__bytes_write.sum",
    "dram__bytes.sum.peak_sustained",
    "dram__cycles_elapsed.avg.per_second",
    "lts__t_bytes.sum",
    "device__attribute_l2_cache_size",
    "device__attribute_display_name",
]

COLUMNS = ["frame", "scene", "triangles", "bvh_bytes", "bvh_bytes_per_triangle", "l2_bytes", "bvh_over_l2",
           "l2_hit_pct", "l1_hit_pct", "dram_bytes", "dram_gb_per_s", "dram_pct_of_peak", "dram_peak_gb_per_s",
           "kernel_ms", "frame_ms", "rays", "builder", "kernel", "gpu"]


def _f(x) -> float:
    try:
        x = float(x)
    except (TypeError, ValueError):
        return NAN
    return x


def frame_row(raw_dir) -> dict | None:
    """One frame's row from raw/<frame>/ (None without an ncu_raw.csv): its longest frame kernel."""
    raw = Path(raw_dir)
    text = read_raw_file(raw, "ncu_raw.csv")
    if text is None:
        return None
    recs = [r for r in read_raw_csv(text) if is_frame_kernel(r["kernel"])]
    if not recs:
        return None
    meta = json.loads(read_raw_file(raw, "target.json") or "{}")
    rec = max(recs, key=lambda r: metric(r, "gpu__time_duration.sum", default=0.0))
    ns = metric(rec, "gpu__time_duration.sum")
    dram = metric(rec, "dram__bytes.sum")
    if math.isnan(dram):
        dram = metric(rec, "dram__bytes_read.sum") + metric(rec, "dram__bytes_write.sum", default=0.0)
    peak = metric(rec, "dram__bytes.sum.peak_sustained") * metric(rec, "dram__cycles_elapsed.avg.per_second")
    l2 = metric(rec, "device__attribute_l2_cache_size")
    if math.isnan(l2):  # the device's properties, as the target recorded them
        l2 = _f((meta.get("device") or {}).get("l2_bytes"))
    n = _f(meta.get("triangles"))
    bvh = _f((meta.get("bvh_stats") or {}).get("bytes"))
    warm = [_f(x) for x in meta.get("warmup_frame_ms") or []]
    warm = [x for x in warm if not math.isnan(x)]
    gpu = rec["metrics"].get("device__attribute_display_name")
    return {
        "frame": raw.name, "scene": meta.get("scene", "?"), "triangles": n, "bvh_bytes": bvh,
        "bvh_bytes_per_triangle": bvh / n if n > 0 else NAN, "l2_bytes": l2,
        "bvh_over_l2": bvh / l2 if l2 > 0 else NAN,
        "l2_hit_pct": metric(rec, "lts__t_sector_hit_rate.pct"), "l1_hit_pct": metric(rec, "l1tex__t_sector_hit_rate.pct"),
        "dram_bytes": dram, "dram_gb_per_s": dram / ns if ns > 0 else NAN,  # bytes per ns = GB/s
        "dram_pct_of_peak": metric(rec, "dram__throughput.avg.pct_of_peak_sustained_elapsed"),
        "dram_peak_gb_per_s": peak / 1e9, "kernel_ms": ns / 1e6,
        "frame_ms": min(warm) if warm else NAN,  # the fastest unprofiled warm-up frame
        "rays": _f(meta.get("rays")), "builder": meta.get("builder"), "kernel": short_name(rec["kernel"]),
        "gpu": gpu if isinstance(gpu, str) else (meta.get("device") or {}).get("gpu"),
    }


def build_table(out):
    """memory_bound's rows (a DataFrame, by triangles) from out/raw/*/."""
    import pandas as pd

    rows = [r for r in (frame_row(p) for p in sorted(Path(out).glob("raw/*")) if p.is_dir()) if r]
    if not rows:
        raise RtbenchError(f"{out}: no profiled frame yet (no raw/<frame>/ncu_raw.csv)")
    df = pd.DataFrame(rows, columns=COLUMNS)
    for c in ("triangles", "bvh_bytes", "l2_bytes", "dram_bytes", "rays"):  # counts stay exact in the CSV
        df[c] = pd.to_numeric(df[c], errors="coerce").round().astype("Int64")
    return df.sort_values("triangles").reset_index(drop=True)


def l2_crossing(df, bytes_per_triangle=None) -> tuple[float, float] | None:
    """(triangles, L2 bytes) where the BVH's bytes equal the L2 size: the L2 over the median BVH
    bytes a triangle (the table's, else ``bytes_per_triangle``); None without both."""
    import pandas as pd

    l2 = pd.to_numeric(df.get("l2_bytes"), errors="coerce").dropna() if "l2_bytes" in df else pd.Series(dtype=float)
    bpt = pd.to_numeric(df.get("bvh_bytes_per_triangle"), errors="coerce").dropna() if "bvh_bytes_per_triangle" in df \
        else pd.Series(dtype=float)
    bpt = float(bpt[bpt > 0].median()) if (bpt > 0).any() else (bytes_per_triangle or NAN)
    l2 = float(l2[l2 > 0].iloc[0]) if (l2 > 0).any() else NAN
    if math.isnan(l2) or not bpt or math.isnan(bpt):
        return None
    return l2 / bpt, l2


def _mib(b) -> str:
    return f"{b / 2**20:.0f} MiB"


def plot(df, path, bytes_per_triangle=None):
    """L2 hit % (left axis; L1 dashed) and DRAM throughput % of peak (right) against triangles (log),
    the L2 crossing marked; None when nothing is measured."""
    from . import plots

    d = df.dropna(subset=["triangles"])
    d = d[d.triangles > 0].sort_values("triangles")
    if d.empty or d[["l2_hit_pct", "dram_pct_of_peak"]].isna().all().all():
        return None
    plt = plots._plt()
    fig, ax = plt.subplots(figsize=(7.5, 4.4))
    ax.plot(d.triangles, d.l2_hit_pct, "-o", color=plots.COLORS[0], label="L2 hit rate")
    if d.l1_hit_pct.notna().any():
        ax.plot(d.triangles, d.l1_hit_pct, "--s", ms=4, color=plots.COLORS[0], alpha=0.5, label="L1 hit rate")
    ax.set_ylabel("hit rate, % of sectors", color=plots.COLORS[0])
    ax.set_ylim(0, 105)
    ax.set_xscale("log")
    ax.set_xlabel("triangles")
    ax.grid(True, which="both", alpha=0.3)
    ax2 = ax.twinx()
    ax2.plot(d.triangles, d.dram_pct_of_peak, "-^", color=plots.COLORS[1], label="DRAM throughput")
    ax2.set_ylabel("DRAM throughput, % of peak", color=plots.COLORS[1])
    top = d.dram_pct_of_peak.max()
    ax2.set_ylim(0, max(10.0, 1.15 * top) if not math.isnan(top) else 100)
    cross = l2_crossing(d, bytes_per_triangle)
    if cross:
        x, l2 = cross
        ax.axvline(x, ls=":", color="k")
        ax.text(x * 1.12, 3, f"BVH > L2 (L2 = {_mib(l2)})", rotation=90, va="bottom", fontsize=8)
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2s = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2s, fontsize=8, loc="center left")
    names = {str(g) for g in d.gpu.dropna()} if "gpu" in d else set()
    ax.set_title(f"{d.kernel.iloc[0] if 'kernel' in d else 'frame'} at {', '.join(sorted(names)) or 'the GPU'}: "
                 "L2 and DRAM against scene size", fontsize=9)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    return plots._save(fig, path)


def _n(x) -> str:
    return f"{x / 1e6:.3g}M" if x >= 1e6 else f"{x:,.0f}"


def caption(df, bytes_per_triangle=None) -> str:
    """The figure in one sentence, every number from the table."""
    d = df.dropna(subset=["triangles"]).sort_values("triangles")
    if d.empty:
        return "L2 hit rate and DRAM throughput against triangles"
    a, b = d.iloc[0], d.iloc[-1]

    def move(col, unit):
        x, y = _f(a[col]), _f(b[col])
        if math.isnan(x) or math.isnan(y):
            return "is not measured"
        verb = "falls" if y < x else "rises" if y > x else "stays"
        return f"{verb} from {x:.1f}% to {y:.1f}%{unit}" if verb != "stays" else f"stays at {x:.1f}%{unit}"

    s = (f"L2 hit rate (left) and DRAM throughput (right) of {a.get('kernel', 'the frame')} against triangles: "
         f"from {_n(a.triangles)} to {_n(b.triangles)} triangles the L2 hit rate {move('l2_hit_pct', '')} and "
         f"DRAM throughput {move('dram_pct_of_peak', ' of peak')}")
    if not math.isnan(_f(b.dram_gb_per_s)):
        s += f" ({b.dram_gb_per_s:.0f} GB/s at the largest)"
    cross = l2_crossing(d, bytes_per_triangle)
    if cross:
        s += f"; the dotted line: the BVH outgrows the {_mib(cross[1])} L2 at about {_n(cross[0])} triangles"
    return s + "."


def write_outputs(out) -> list[str]:
    """memory_bound.csv and memory_bound.png from out/raw/; returns lines to print."""
    out = Path(out)
    df = build_table(out)
    tmp = out / ".memory_bound.csv.tmp"
    df.to_csv(tmp, index=False, float_format="%.6g")
    os.replace(tmp, out / "memory_bound.csv")
    png = plot(df, out / "memory_bound.png")
    lines = [f"{r.frame}: {_n(r.triangles)} triangles, L2 hit {r.l2_hit_pct:.1f}%, DRAM {r.dram_gb_per_s:.0f} GB/s "
             f"({r.dram_pct_of_peak:.1f}% of peak), {r.kernel_ms:.3f} ms under ncu" for r in df.itertuples()]
    return lines + ([f"figure: {png}"] if png else [])
