"""Plots of a profile, mirroring the thesis's Figures 5.5 (FLOP kinds, GFLOP/s), 5.6 (why warps
stall) and 5.7 (the arithmetic instruction mix), plus bytes fetched per ray, the roofline of the
profiled frames and the per-pixel BVH cost heat map (nodes visited + triangles tested), one bar group or image per backend."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

COLORS = ["#4c72b0", "#dd8452", "#55a868", "#c44e52", "#8172b3", "#937860"]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path) -> Path:
    """savefig to a temporary name, then rename: never a half-written PNG."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=110, bbox_inches="tight")
    _plt().close(fig)
    os.replace(tmp, path)
    return path


def _grouped_barh(ax, labels, series: dict, fmt="{:.0%}"):
    """Horizontal bars: one row per label, one bar per backend."""
    n = max(1, len(series))
    h = 0.8 / n
    y = np.arange(len(labels))
    for i, (name, vals) in enumerate(series.items()):
        pos = y - 0.4 + h * (i + 0.5)
        ax.barh(pos, vals, height=h, color=COLORS[i % len(COLORS)], label=name)
        for p, v in zip(pos, vals):
            if v and not math.isnan(v):
                ax.text(v, p, " " + fmt.format(v), va="center", fontsize=7)
    ax.set_yticks(y)
    ax.set_yticklabels(labels)
    ax.invert_yaxis()
    if n > 1:
        ax.legend(fontsize=8, loc="lower right")


def plot_flops(totals: dict, path):
    """Figure 5.5: left the FLOPs by kind (add, mul, fma; single and double precision), right the
    achieved GFLOP/s against the GPU's FP32 peak."""
    plt = _plt()
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 3.8), gridspec_kw={"width_ratios": [3, 2]})
    kinds = [f"{p} {k}" for p in ("fp32", "fp64") for k in ("add", "mul", "fma")]
    series = {}
    for backend, t in totals.items():
        d = {f"{r['precision']} {r['kind']}": r["flop"] for r in t["flops"]}
        series[backend] = [d.get(k, 0.0) for k in kinds]
    _grouped_barh(a, kinds, series, fmt="{:.3g}")
    a.set_xlabel("FLOP per profiled frame (fma = 2)")
    a.set_title("Kinds of FLOPs")
    names = list(totals)
    x = np.arange(len(names))
    got = [totals[n]["fp32_gflops"] for n in names]
    peak = [totals[n]["fp32_peak_gflops"] for n in names]
    b.bar(x - 0.2, got, 0.4, color=COLORS[0], label="achieved FP32")
    b.bar(x + 0.2, peak, 0.4, color="#bbbbbb", label="FP32 peak")
    for xi, g, p in zip(x, got, peak):
        if p and not math.isnan(p) and not math.isnan(g):
            b.text(xi - 0.2, g, f"{g:.0f}\n({100 * g / p:.1f}%)", ha="center", va="bottom", fontsize=7)
    b.set_yscale("log")
    finite = [g for g in got if g and not math.isnan(g)]
    if finite:
        b.set_ylim(bottom=min(finite) / 5)
    b.set_xticks(x)
    b.set_xticklabels(names)
    b.set_ylabel("GFLOP/s")
    b.set_title("GFLOP/s against peak")
    b.legend(fontsize=8)
    fig.suptitle("Floating-point work of the frame kernel(s) (cf. thesis Figure 5.5)")
    return _save(fig, path)


def plot_stalls(totals: dict, path, top: int = 9):
    """Figure 5.6: shares of the reasons warps stall."""
    plt = _plt()
    score = {}
    for t in totals.values():
        for r in t["stalls"]:
            if r["reason"] != "selected" and not math.isnan(r["share"]):
                score[r["reason"]] = score.get(r["reason"], 0.0) + r["share"]
    reasons = sorted(score, key=lambda k: -score[k])[:top]
    labels = []
    thesis = {r["reason"]: r["thesis_name"] for t in totals.values() for r in t["stalls"]}
    for r in reasons:
        labels.append(f"{r} ({thesis.get(r, 'other')})")
    series = {}
    for backend, t in totals.items():
        d = {r["reason"]: r["share"] for r in t["stalls"]}
        series[backend] = [d.get(r, 0.0) for r in reasons]
    fig, ax = plt.subplots(figsize=(9, 0.45 * len(reasons) + 1.5))
    _grouped_barh(ax, labels, series)
    ax.set_xlabel("share of stalled warp samples")
    ax.set_title("Why warps stall: ncu reason (thesis's Nsight name) (cf. thesis Figure 5.6)")
    return _save(fig, path)


def plot_instructions(totals: dict, path, top: int = 14):
    """Figure 5.7: which instructions run and in what proportion."""
    plt = _plt()
    score = {}
    for t in totals.values():
        for r in t["instructions"]:
            score[r["category"]] = score.get(r["category"], 0.0) + r["share"]
    cats = sorted(score, key=lambda k: -score[k])[:top]
    series = {}
    for backend, t in totals.items():
        d = {r["category"]: r["share"] for r in t["instructions"]}
        series[backend] = [d.get(c, 0.0) for c in cats]
    fig, ax = plt.subplots(figsize=(9, 0.4 * len(cats) + 1.5))
    _grouped_barh(ax, cats, series, fmt="{:.1%}")
    ax.set_xlabel("share of executed thread instructions")
    ax.set_title("Instruction mix of the frame kernel(s) (cf. thesis Figure 5.7)")
    return _save(fig, path)


def plot_bytes(totals: dict, path):
    """Bytes fetched per ray at each memory level (chapter 6: float3 padded to float4)."""
    plt = _plt()
    levels = []
    for t in totals.values():
        for r in t["bytes_per_ray"]:
            if r["level"] not in levels and r["level"] != "L1 all":
                levels.append(r["level"])
    series = {}
    for backend, t in totals.items():
        d = {r["level"]: r["bytes_per_ray"] for r in t["bytes_per_ray"]}
        series[backend] = [d.get(lv, 0.0) for lv in levels]
    fig, ax = plt.subplots(figsize=(9, 0.5 * len(levels) + 1.5))
    _grouped_barh(ax, levels, series, fmt="{:.0f} B")
    ax.set_xlabel("bytes per ray (primary + shadow rays of the profiled frame)")
    ax.set_title("Memory traffic per ray")
    return _save(fig, path)


def plot_roofline(totals: dict, path):
    """The roofline (log-log): achieved FP32 FLOP/s against arithmetic intensity (FP32 FLOP per
    byte moved), one point per profiled frame and memory level (DRAM, L2), under the GPU's flat
    FP32 roof and its DRAM and L2 bandwidth slopes (the highest each frame's ncu run measured)."""
    plt = _plt()
    rows = [r for t in totals.values() for r in t.get("roofline", [])]
    fig, ax = plt.subplots(figsize=(9, 5.6))

    def best(key):
        v = [r[key] for r in rows if r[key] and not math.isnan(r[key])]
        return max(v) if v else float("nan")

    ai = [r["intensity_flop_per_byte"] for r in rows if r["intensity_flop_per_byte"] > 0]
    pf = best("peak_fp32_flop_per_s")
    lo = min(ai + [0.1]) / 10
    hi = max(ai + [100.0]) * 10
    xs = np.logspace(math.log10(lo), math.log10(hi), 200)
    styles = {"DRAM": ("o", "-"), "L2": ("s", "--")}
    for level, (_, ls) in styles.items():
        pb = max([r["peak_bytes_per_s"] for r in rows if r["level"] == level and not math.isnan(r["peak_bytes_per_s"])],
                 default=float("nan"))
        if math.isnan(pb):
            continue
        ys = xs * pb if math.isnan(pf) else np.minimum(xs * pb, pf)
        ax.plot(xs, ys, ls, color="#555555", lw=1.2, label=f"{level} roof {pb / 1e12:.2f} TB/s")
    if not math.isnan(pf):
        ax.axhline(pf, color="#222222", lw=1.5, alpha=0.4)
        ax.text(hi, pf, f"FP32 {pf / 1e12:.1f} TFLOP/s ", ha="right", va="bottom", fontsize=8)
    for i, (name, t) in enumerate(totals.items()):
        for r in t.get("roofline", []):
            x, y = r["intensity_flop_per_byte"], r["flop_per_s"]
            if not (x > 0 and y > 0):
                continue
            mk = styles.get(r["level"], ("^", ":"))[0]
            lab = f"{t.get('frame') or name}" if r["level"] == "DRAM" else None
            ax.plot([x], [y], mk, color=COLORS[i % len(COLORS)], ms=8, mfc="none" if r["level"] == "L2" else None,
                    label=lab)
            pct = r["pct_of_attainable"]
            ax.annotate(r["level"] + ("" if math.isnan(pct) else f" {pct:.1f}%"), (x, y), textcoords="offset points",
                        xytext=(6, -10), fontsize=7, color=COLORS[i % len(COLORS)])
    ax.set_xscale("log")
    ax.set_yscale("log")
    ys = [r["flop_per_s"] for r in rows if r["flop_per_s"] > 0]
    if ys:
        ax.set_ylim(min(ys) / 10, (pf if not math.isnan(pf) else max(ys)) * 3)
    ax.set_xlim(lo, hi)
    ax.set_xlabel("arithmetic intensity [FP32 FLOP per byte moved] (filled: DRAM bytes, open: L2 bytes)")
    ax.set_ylabel("achieved FP32 [FLOP/s] (add + mul + 2 fma)")
    gpus = sorted({r["gpu"] for r in rows})
    ax.set_title(f"Roofline of the profiled frames on {', '.join(gpus)}\n(labels: % of the roof above the point)",
                 fontsize=10)
    ax.grid(True, which="both", alpha=0.2)
    ax.legend(fontsize=7, loc="lower right")
    return _save(fig, path)


def plot_heatmap(heat: np.ndarray, path, title: str):
    """The classic BVH cost picture: per pixel, nodes visited + triangles tested (primary and
    shadow ray together)."""
    plt = _plt()
    heat = np.asarray(heat)
    h, w = heat.shape
    fig, ax = plt.subplots(figsize=(7, 7 * h / w + 0.6))
    im = ax.imshow(heat, cmap="inferno", interpolation="nearest",
                   vmax=max(1.0, float(np.percentile(heat, 99.5))))
    ax.set_axis_off()
    ax.set_title(f"{title}\nmean {heat.mean():.1f}, max {int(heat.max())} per pixel", fontsize=10)
    cb = fig.colorbar(im, ax=ax, fraction=0.035, pad=0.02)
    cb.set_label("nodes visited + triangles tested")
    return _save(fig, path)


def plot_all(totals: dict, out_dir) -> list[Path]:
    """The figures of every backend profiled with ncu (none without totals)."""
    if not totals:
        return []
    out = Path(out_dir)
    paths = [plot_flops(totals, out / "fig5_5_flops.png")]
    if any(t["stalls"] for t in totals.values()):
        paths.append(plot_stalls(totals, out / "fig5_6_stalls.png"))
    if any(t["instructions"] for t in totals.values()):
        paths.append(plot_instructions(totals, out / "fig5_7_instructions.png"))
    if any(t["bytes_per_ray"] for t in totals.values()):
        paths.append(plot_bytes(totals, out / "bytes_per_ray.png"))
    if any(t.get("roofline") for t in totals.values()):
        paths.append(plot_roofline(totals, out / "roofline.png"))
    return paths
