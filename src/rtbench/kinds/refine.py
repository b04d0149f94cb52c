"""The ``refine`` kind (experiments/refine.toml, chapter 6's outlook): coarse to fine on the cell's
backend, scene and resolution against the same backend's full frame (rtbench.core.refine):
rays, time and PSNR per step, one refine.csv row each.
"""

from __future__ import annotations

import pandas as pd

from .. import plots
from ..core.refine import TIMING_NAMES
from ..section import Section
from .base import Kind


class Refine(Kind):
    name = "refine"

    def measure(self, ctx) -> dict:
        from ..core.camera import frame
        from ..core.refine import STEPS, TOL, compare_refined, render_refined

        c, b = ctx.cell, ctx.backend
        prep = ctx.prepared()
        cam = frame(ctx.scene, c.width, c.height)
        render_refined(b, prep, cam, c.width, c.height, STEPS[0], TOL)  # warm-up (JIT, caches)
        rows = compare_refined(b, prep, cam, c.width, c.height, STEPS, max(1, c.repeats))
        for r in rows:
            r.update({"experiment": c.experiment, "backend": b.name, "scene": c.scene,
                      "triangles": ctx.scene.n_triangles, "width": c.width, "height": c.height})
        return {"refine": rows}

    def figures(self, run, tables, out) -> dict:
        return plots.draw_each({"fig_refine": lambda: fig_refine(tables.get("refine"), out / "fig_refine.png")})

    def sections(self, run, tables, figures) -> list:
        if not figures.get("fig_refine"):
            return []
        s = Section("6 Outlook: coarse to fine", "refine")
        s.p("The thesis's last idea: render every STEP-th pixel first, then trace only the cells whose "
            "corners disagree (rtbench/refine.py). Rays, time and PSNR against the same backend's full "
            "frame: a backend with its own coarse to fine (cuda's kernels, numba's parallel loop) on its "
            "frame time (GPU time, kernel time), any other through the host pipeline on wall time. "
            "work_fraction, where the backend counts its traversal, is the traced pixels' share of the "
            "full frame's work: 1 / it bounds the speed-up. The table (refine.csv) is under More tables.")
        s.figure("fig_refine", figures.get("fig_refine"), "Coarse to fine: PSNR against rays traced; speed-up per step")
        return [s]


# ---------------------------------------------------------------- figures

def fig_refine(rf: pd.DataFrame, path: Path) -> Path | None:
    """Left: PSNR against the fraction of the full frame's rays, a line per frame (one backend's:
    the pictures agree across backends). Right: the speed-up per step, a line per backend and frame
    (the median of its rounds, the band their range): GPU or kernel time for native coarse to fine,
    else the host pipeline's wall time."""
    need = {"backend", "scene", "width", "height", "step", "ray_fraction", "psnr_db", "speedup"}
    if rf is None or rf.empty or not need <= set(rf.columns):
        return None
    fig, axes = plots.plt.subplots(1, 2, figsize=(11, 4.2))
    from rtbench.tracers import REFERENCE

    shown = REFERENCE if REFERENCE in set(rf.backend) else sorted(rf.backend.unique())[0]
    keys = ["scene", "width", "height", "step"]
    for i, ((sc, w, h), d) in enumerate(rf[rf.backend == shown].groupby(keys[:3])):
        d = d.groupby("step", as_index=False)[["ray_fraction", "psnr_db"]].median().sort_values("step")  # rounds
        axes[0].plot(d.ray_fraction, d.psnr_db, color=f"C{i % 10}", marker="o", ms=4, label=f"{sc} {w}x{h}")
        for x, y, st in zip(d.ray_fraction, d.psnr_db, d.step):
            axes[0].annotate(str(st), (x, y), fontsize=6, xytext=(2, 2), textcoords="offset points")
    timing = rf["timing"] if "timing" in rf.columns else pd.Series("wall", index=rf.index)
    # one line per backend and frame: frames differ (the cow gains, the sphere loses), a median
    # over them would hide both; the band is the range over the rounds where there are rounds
    styles = ["-", "--", ":", "-."]
    frames = list(dict.fromkeys(f"{sc} {w}x{h}" for sc, w, h in zip(rf.scene, rf.width, rf.height)))
    rounds = int(rf["round"].nunique()) if "round" in rf.columns else 1
    for i, (b, d) in enumerate(rf.assign(timing=timing).groupby("backend")):
        how = TIMING_NAMES.get(d.timing.iloc[0], TIMING_NAMES["wall"])
        for (sc, w, h), e in d.groupby(keys[:3], sort=False):
            g = e.groupby("step").speedup.agg(["median", "min", "max"]).reset_index()
            style = dict(color=f"C{i % 10}", ls=styles[frames.index(f"{sc} {w}x{h}") % len(styles)])
            axes[1].plot(g.step, g["median"], marker="o", ms=4, label=f"{b} {sc} {w}x{h} ({how})", **style)
            if rounds > 1:
                axes[1].fill_between(g.step, g["min"], g["max"], alpha=0.12, color=style["color"], lw=0)
        if "work_fraction" in d.columns and d.work_fraction.notna().any():  # 1 / work share bounds it
            bound = (1.0 / d.work_fraction).groupby(d.step).median()
            axes[1].plot(bound.index, bound.values, ls="--", lw=1, color="0.4", label=f"{b}: bound, 1 / work traced")
    axes[0].set_xlabel("rays traced / full frame's")
    axes[0].set_ylabel("PSNR against the full frame (dB)")
    axes[0].set_title(f"the picture ({shown}'s frames)", fontsize=9)
    axes[0].legend(fontsize=7)
    axes[1].set_xlabel("step (every STEP-th pixel first)")
    axes[1].set_ylabel("speed-up over the backend's full frame")
    axes[1].set_title("the time, per frame" + (f": median of {rounds} rounds, band = their range" if rounds > 1 else
                                                 " (one round: no band)"), fontsize=9)
    axes[1].axhline(1.0, color="0.5", lw=0.8)
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1))
    fig.suptitle("Coarse to fine (chapter 6's outlook): fewer rays, the same picture, the time it saves", y=1.02)
    return plots.save(fig, path)
