"""The thesis's figures from a run folder (matplotlib, Agg): ours solid, the thesis's dashed.

Figure 5.1  triangles (log) against FPS, a line per resolution, one figure per backend
Figure 5.4  pixels against FPS for the sphere and the cow, a line per backend
Figures 5.2, 5.3  the sphere and the cow rendered at 320x240, 640x480 and 1024x768
FLOP budget  brute force and BVH bounds against the measured FPS (log scale)
Block size   frame time per block shape
Scaling      build time, frame time and memory against triangles, a line per backend (issue 5)
Peers        full-frame FPS of every GPU backend on the same frames (issue 5)
Refine       coarse to fine: PSNR against the share of rays traced, per step (chapter 6's outlook)
"""

from __future__ import annotations

import io
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

from . import results  # noqa: E402
from .core.refine import TIMING_NAMES  # noqa: E402

DPI = 110


def _save(fig, path: Path) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI, bbox_inches="tight")
    plt.close(fig)
    return results.atomic_write(path, buf.getvalue())


def _res_key(r: str) -> int:
    w, h = r.split("x")
    return int(w) * int(h)


def fig_5_1(summary: pd.DataFrame, backend: str, thesis: pd.DataFrame | None, path: Path) -> Path | None:
    s = summary[(summary.experiment == "a1-planes") & (summary.backend == backend)].copy()
    if s.empty:
        return None
    s["resolution"] = s.width.astype(str) + "x" + s.height.astype(str)
    fig, ax = plt.subplots(figsize=(8, 4.8))
    for i, res in enumerate(sorted(s.resolution.unique(), key=_res_key)):
        d = s[s.resolution == res].sort_values("triangles")
        color = f"C{i}"
        ax.plot(d.triangles, d.fps, "o-", color=color, label=f"{res} ({backend})")
        if thesis is not None and res in thesis.columns:
            t = thesis[res].dropna()
            ax.plot(t.index, t.values, "s--", color=color, alpha=0.6, label=f"{res} (thesis)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("triangles (plane)")
    ax.set_ylabel("FPS (median)")
    ax.set_title(f"Figure 5.1: FPS over triangles, {backend} (solid) and the thesis's GTX 1060 (dashed)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return _save(fig, path)


def fig_5_4(summary: pd.DataFrame, thesis: pd.DataFrame | None, path: Path) -> Path | None:
    s = summary[summary.experiment == "a2-objects"].copy()
    if s.empty:
        return None
    s["pixels"] = s.width * s.height
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2), sharey=True)
    for ax, scene in zip(axes, ("sphere", "cow")):
        d = s[s.scene == scene]
        for i, b in enumerate(d.backend.unique()):
            e = d[d.backend == b].sort_values("pixels")
            ax.plot(e.pixels, e.fps, "o-", color=f"C{i}", label=b)
        if thesis is not None and f"{scene}_fps" in thesis.columns:
            ax.plot(thesis["pixels"], thesis[f"{scene}_fps"], "s--", color="k", alpha=0.6, label="thesis (GTX 1060)")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("pixels")
        ax.set_title(f"{scene} ({int(d.triangles.iloc[0]) if len(d) else '?'} triangles)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    axes[0].set_ylabel("FPS (median)")
    fig.suptitle("Figure 5.4: FPS over pixels, ours (solid) and the thesis (dashed)")
    return _save(fig, path)


def render_backend(run: Path) -> str | None:
    """The thesis's renders are CUDA renders: show the closest backend's, by what each declares
    (a GPU backend first, then one tracing rtbench's own BVH, then registry order)."""
    from rtbench import tracers

    have = {p.name.split("__")[0] for p in (run / "renders").glob("*.png")}
    known = tracers.names()

    def rank(b):
        if b not in known:  # a backend not installed here: last
            return (True, True, len(known), b)
        return (tracers.declared(b, "kind") != "gpu", tracers.declared(b, "own_bvh", True), known.index(b), b)

    return min(have, key=rank) if have else None


def fig_renders(run: Path, scene: str, number: str, path: Path) -> Path | None:
    """The scene at the three resolutions, each drawn at its own pixel size relative to the others."""
    from PIL import Image

    b = render_backend(run)
    files = [(f.stem.split("__")[-1], f) for f in (run / "renders").glob(f"{b}__{scene}__*.png")]
    files = sorted(files, key=lambda rf: _res_key(rf[0]))
    if not files:
        return None
    widths = [int(r.split("x")[0]) for r, _ in files]
    fig, axes = plt.subplots(1, len(files), figsize=(10, 3.4), gridspec_kw={"width_ratios": widths})
    axes = axes if len(files) > 1 else [axes]
    for ax, (r, f) in zip(axes, files):
        ax.imshow(Image.open(f))
        ax.set_title(r, fontsize=9)
        ax.axis("off")
    fig.suptitle(f"Figure {number}: {scene} rendered by {b}")
    return _save(fig, path)


def fig_flop_budget(fb: pd.DataFrame, path: Path) -> Path | None:
    if fb is None or fb.empty:
        return None
    labels = [f"{c}\n[{d}]" for c, d in zip(fb.case, fb.device)]
    colors = ["0.55" if c.startswith("brute") else ("C0" if c.startswith("BVH") else "C3") for c in fb.case]
    fig, ax = plt.subplots(figsize=(9, 0.45 * len(fb) + 1.5))
    y = range(len(fb))[::-1]
    ax.barh(list(y), fb.fps, color=colors)
    for yi, v in zip(y, fb.fps):
        ax.text(v, yi, f" {v:,.3g}", va="center", fontsize=7)
    ax.set_yticks(list(y))
    ax.set_yticklabels(labels, fontsize=7)
    ax.set_xscale("log")
    ax.set_xlabel("FPS at 1920x1080, the cow (bound from peak FP32, or measured)")
    ax.set_title("FLOP budget: brute force (grey), with the BVH (blue), measured (red)")
    ax.grid(True, axis="x", which="both", alpha=0.3)
    return _save(fig, path)


def fig_block_size(bs: pd.DataFrame, path: Path) -> Path | None:
    if bs is None or bs.empty:
        return None
    fig, ax = plt.subplots(figsize=(8, 4))
    for i, b in enumerate(bs.backend.unique()):
        d = bs[bs.backend == b]
        x = range(len(d))
        err = [d.frame_ms_median - d.frame_ms_q1, d.frame_ms_q3 - d.frame_ms_median]
        ax.bar([xi + 0.4 * i for xi in x], d.frame_ms_median, 0.4, yerr=err, color=f"C{i}", label=b)
        ax.set_xticks(list(x))
        ax.set_xticklabels(d.block, rotation=45)
    ax.set_ylabel("frame ms (median, IQR)")
    ax.set_title("Block size: the cow at 1024x768 (the thesis found 16x16 best)")
    ax.legend()
    return _save(fig, path)


def fig_scaling(sc: pd.DataFrame, path: Path) -> Path | None:
    """Figure 5.1 continued: planes of 8 to 8M triangles (lines) and the models (markers)."""
    if sc is None or sc.empty or not {"backend", "scene", "triangles"} <= set(sc.columns):
        return None
    panels = [("build_ms", "BVH build ms"), ("frame_ms", "full frame ms (1024x768)"), ("mem_bytes", "memory bytes")]
    panels = [(c, t) for c, t in panels if c in sc.columns and (pd.to_numeric(sc[c], errors="coerce") > 0).any()]
    if not panels:
        return None
    fig, axes = plt.subplots(1, len(panels), figsize=(5 * len(panels), 4.2), squeeze=False)
    planes = sc.scene.str.startswith("plane:")
    for ax, (col, title) in zip(axes[0], panels):
        for i, b in enumerate(sc.backend.unique()):
            d = sc[(sc.backend == b) & planes & (sc[col] > 0)].sort_values("triangles")
            m = sc[(sc.backend == b) & ~planes & (sc[col] > 0)]
            ax.plot(d.triangles, d[col], "-o", color=f"C{i}", ms=3, label=b)
            ax.plot(m.triangles, m[col], "s", color=f"C{i}", ms=5, mfc="none")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("triangles (planes: lines; models: squares)")
        ax.set_title(title)
        ax.grid(True, which="both", alpha=0.3)
    axes[0][0].legend(fontsize=8)
    fig.suptitle("Scaling: Figure 5.1 continued to 8,388,608 triangles", y=1.03)
    return _save(fig, path)


def fig_peers(pe: pd.DataFrame, path: Path) -> Path | None:
    """Full-frame FPS per frame (scene at resolution), a bar per GPU backend."""
    if pe is None or pe.empty or not {"backend", "scene", "width", "height", "fps"} <= set(pe.columns):
        return None
    pe = pe.assign(frame=pe.scene + "\n" + pe.width.astype(str) + "x" + pe.height.astype(str))
    frames = list(dict.fromkeys(pe.sort_values(["scene", "width"]).frame))
    backends = list(pe.backend.unique())
    w = 0.8 / max(1, len(backends))
    fig, ax = plt.subplots(figsize=(max(8, 1.3 * len(frames)), 4.5))
    for i, b in enumerate(backends):
        d = pe[pe.backend == b].set_index("frame").reindex(frames)
        ax.bar([x + i * w for x in range(len(frames))], d.fps, w, color=f"C{i}", label=b)
    ax.set_xticks([x + 0.4 - w / 2 for x in range(len(frames))])
    ax.set_xticklabels(frames, fontsize=8)
    ax.set_yscale("log")
    ax.set_ylabel("full-frame FPS (median)")
    ax.set_title("Peers: every GPU backend on the same frames and rays")
    ax.grid(True, axis="y", which="both", alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def fig_refine(rf: pd.DataFrame, path: Path) -> Path | None:
    """Left: PSNR against the fraction of the full frame's rays, a line per frame (one backend's:
    the pictures agree across backends). Right: the speed-up per step, a line per backend (median
    over its frames, the band their range): GPU or kernel time for native coarse to fine, else
    the host pipeline's wall time."""
    need = {"backend", "scene", "width", "height", "step", "ray_fraction", "psnr_db", "speedup"}
    if rf is None or rf.empty or not need <= set(rf.columns):
        return None
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    from rtbench.tracers import REFERENCE

    shown = REFERENCE if REFERENCE in set(rf.backend) else sorted(rf.backend.unique())[0]
    for i, ((sc, w, h), d) in enumerate(rf[rf.backend == shown].groupby(["scene", "width", "height"])):
        d = d.sort_values("step")
        axes[0].plot(d.ray_fraction, d.psnr_db, color=f"C{i % 10}", marker="o", ms=4, label=f"{sc} {w}x{h}")
        for x, y, st in zip(d.ray_fraction, d.psnr_db, d.step):
            axes[0].annotate(str(st), (x, y), fontsize=6, xytext=(2, 2), textcoords="offset points")
    timing = rf["timing"] if "timing" in rf.columns else pd.Series("wall", index=rf.index)
    for i, (b, d) in enumerate(rf.assign(timing=timing).groupby("backend")):
        g = d.groupby("step").speedup.agg(["median", "min", "max"]).reset_index()
        style = dict(color=f"C{i % 10}")
        how = TIMING_NAMES.get(d.timing.iloc[0], TIMING_NAMES["wall"])
        label = f"{b} ({how})"
        axes[1].plot(g.step, g["median"], marker="o", ms=4, label=label, **style)
        axes[1].fill_between(g.step, g["min"], g["max"], alpha=0.12, **style)
        if "work_fraction" in d.columns and d.work_fraction.notna().any():  # 1 / work share bounds it
            bound = (1.0 / d.work_fraction).groupby(d.step).median()
            axes[1].plot(bound.index, bound.values, ls="--", lw=1, label=f"{b}: bound, 1 / work traced", **style)
    axes[0].set_xlabel("rays traced / full frame's")
    axes[0].set_ylabel("PSNR against the full frame (dB)")
    axes[0].set_title(f"the picture ({shown}'s frames)", fontsize=9)
    axes[0].legend(fontsize=7)
    axes[1].set_xlabel("step (every STEP-th pixel first)")
    axes[1].set_ylabel("speed-up over the backend's full frame")
    axes[1].set_title("the time: median over the frames, band = range", fontsize=9)
    axes[1].axhline(1.0, color="0.5", lw=0.8)
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1))
    fig.suptitle("Coarse to fine (chapter 6's outlook): fewer rays, the same picture, the time it saves", y=1.02)
    return _save(fig, path)


def write_all(run) -> dict[str, Path]:
    """Every figure the run's data allows, under RUN/figures/; name -> path."""
    run = Path(run)
    summary_p = run / "summary.csv"
    if not summary_p.is_file():
        return {}
    try:
        summary = pd.read_csv(summary_p, dtype={"block": str}, keep_default_na=False, na_values=[""])
    except pd.errors.EmptyDataError:  # a run of table-only experiments (regression, refine)
        summary = pd.DataFrame()
    if "block" in summary.columns:
        summary["block"] = summary["block"].fillna("")
    th = results.thesis_tables()
    a2_thesis = th.get("a2")
    out = run / "figures"
    figs = {}
    for b in (summary.backend.unique() if "backend" in summary.columns else []):
        p = fig_5_1(summary, b, th.get("a1"), out / f"fig_5_1_{b}.png")
        if p:
            figs[f"fig_5_1_{b}"] = p
    cand = {
        "fig_5_4": lambda: fig_5_4(summary, a2_thesis, out / "fig_5_4.png") if not summary.empty else None,
        "fig_5_2": lambda: fig_renders(run, "sphere", "5.2", out / "fig_5_2.png"),
        "fig_5_3": lambda: fig_renders(run, "cow", "5.3", out / "fig_5_3.png"),
        "fig_flop_budget": lambda: fig_flop_budget(_csv(run / "flop_budget.csv"), out / "fig_flop_budget.png"),
        "fig_block_size": lambda: fig_block_size(_csv(run / "table_block_size.csv"), out / "fig_block_size.png"),
        "fig_scaling": lambda: fig_scaling(_csv(run / "scaling.csv"), out / "fig_scaling.png"),
        "fig_peers": lambda: fig_peers(_csv(run / "peers.csv"), out / "fig_peers.png"),
        "fig_refine": lambda: fig_refine(_csv(run / "refine.csv"), out / "fig_refine.png"),
    }
    for name, make in cand.items():
        try:
            p = make()
        except Exception as e:  # noqa: BLE001  one figure that cannot be drawn must not cost the report
            print(f"rtbench: warning: {name} not drawn: {type(e).__name__}: {str(e).splitlines()[0][:200]}",
                  file=sys.stderr)
            continue
        if p:
            figs[name] = p
    return figs


def _csv(p: Path):
    if not p.is_file():
        return None
    return pd.read_csv(p, dtype={"block": str})
