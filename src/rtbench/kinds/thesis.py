"""The ``fps`` kind: the thesis's own measurement (chapter 5: warm-up frames, then timed frames,
one samples.csv row each) and everything the thesis makes of it, together:

  Table A.1, Figure 5.1        planes of N triangles at five resolutions (experiment a1-planes)
  Table A.2, Table 5.1,        the sphere and the cow over resolutions (a2-objects),
  Figures 5.4, 5.2 and 5.3     and their renders
  the FLOP budget              chapter 6's bounds against the measured FPS (flop-budget, rtbench.flops)
  block size                   section 3.3.2's block shapes (block-size)
  rays per second              every planes and objects cell, beside its spread

The thesis's own figures (its Appendix A and chapter 6: rtbench/thesis_data, or $RTBENCH_THESIS)
stand beside ours in every table (columns 'thesis', 'speed-up') and as dashed lines in every plot.
Any other experiment of kind fps gets samples.csv and summary.csv rows, and its cells' tables
under the report's More tables.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd

from .. import plots
from ..core.errors import RtbenchError
from ..section import Section
from .base import Kind, sample_row

THESIS_DIR_ENV = "RTBENCH_THESIS"
THESIS_GPU = "GTX 1060 6 GB"  # the thesis's GPU, for labels
USABLE_FPS = 10.0  # Table 5.1: the interactive camera needs about 10 FPS
A1, A2, FLOP_BUDGET, BLOCK_SIZE = "a1-planes", "a2-objects", "flop-budget", "block-size"


class Thesis(Kind):
    name = "fps"

    def measure(self, ctx) -> dict:
        """Warm-up frames, then timed frames; one samples row per timed frame (a PNG of the last
        when the cell renders, for Figures 5.2/5.3)."""
        from ..cells import file_part
        from ..core.camera import frame
        from ..core.imageio import save_png

        c, b = ctx.cell, ctx.backend
        old_block = getattr(b, "block", None)
        if c.block:
            if not b.block_shape:
                raise RtbenchError(f"backend '{b.name}' has no settable block shape")
            bx, by = (int(x) for x in c.block.split("x"))
            b.block = (bx, by)
        try:
            prep = ctx.prepared()
            cam = frame(ctx.scene, c.width, c.height)
            warm = []  # the warm-up frames' times, kept apart from the timed ones (exports mark them)
            for i in range(c.warmup):
                fr = b.render(prep, cam, c.width, c.height)
                warm.append({"experiment": c.experiment, "backend": b.name, "kind": b.kind, "scene": c.scene,
                             "width": c.width, "height": c.height, "block": c.block, "warmup": i,
                             "frame_ms": float(fr.timings.get("frame_ms", float("nan")))})
            rows = []
            for r in range(c.repeats):
                fr = b.render(prep, cam, c.width, c.height)
                rows.append(sample_row(ctx, prep, r, fr))
            if c.render:
                d = ctx.out / "renders"
                d.mkdir(exist_ok=True)
                save_png(d / f"{b.name}__{file_part(c.scene)}__{c.width}x{c.height}.png", fr.image)
            return {"samples": rows, "warmup": warm} if warm else {"samples": rows}
        finally:
            if c.block:
                b.block = old_block

    # ------------------------------------------------------------ tables

    def tables(self, run) -> dict:
        summary, samples = run.summary, run.samples
        out = {}
        if summary.empty or "experiment" not in summary.columns:
            return out
        th = thesis_tables()
        for b in sorted(samples.backend.unique()) if len(samples) else []:
            if ((summary.experiment == A1) & (summary.backend == b)).any():
                out[f"table_a1_{b}"] = table_a1(summary, b, th.get("a1"))
            if ((summary.experiment == A2) & (summary.backend == b)).any():
                out[f"table_a2_{b}"] = table_a2(summary, b, th.get("a2"))
                out[f"table_5_1_{b}"] = table_5_1(summary, b, th.get("5.1"))
        for exp, name in ((A1, "table_rays_a1"), (A2, "table_rays_a2")):
            out[name] = table_rays(summary, exp)
        out["table_block_size"] = table_block_size(summary)
        if FLOP_BUDGET in set(samples.experiment):
            from .. import flops

            out["flop_budget"] = flops.budget(summary, (run.meta.get("machine") or {}).get("gpu"),
                                              gpu_backends=set(samples.backend[samples.kind == "gpu"]))
        return {k: v for k, v in out.items() if v is not None and not v.empty}

    # ------------------------------------------------------------ figures

    def figures(self, run, tables, out: Path) -> dict:
        summary = run.summary
        th = thesis_tables()
        figs = {}
        for b in (summary.backend.unique() if "backend" in summary.columns else []):
            figs[f"fig_5_1_{b}"] = lambda b=b: fig_5_1(summary, b, th.get("a1"), out / f"fig_5_1_{b}.png")
        figs.update({
            "fig_5_4": lambda: fig_5_4(summary, th.get("a2"), out / "fig_5_4.png") if not summary.empty else None,
            "fig_5_2": lambda: fig_renders(run.path, "sphere", "5.2", out / "fig_5_2.png"),
            "fig_5_3": lambda: fig_renders(run.path, "cow", "5.3", out / "fig_5_3.png"),
            "fig_flop_budget": lambda: fig_flop_budget(tables.get("flop_budget"), out / "fig_flop_budget.png",
                                                       _frames(summary, FLOP_BUDGET)),
            "fig_block_size": lambda: fig_block_size(tables.get("table_block_size"), out / "fig_block_size.png",
                                                     block_frame(summary)),
        })
        return plots.draw_each(figs)

    # ------------------------------------------------------------ sections

    def sections(self, run, tables, figures) -> list:
        from .. import flops

        backends, notes = run.backends, run.meta.get("notes", [])
        secs = [h for h in [headline(run)] if h is not None]
        s = Section("5.1 Planes: Table A.1 and Figure 5.1", "planes")
        for b in backends:
            s.table(f"table_a1_{b}", tables.get(f"table_a1_{b}"),
                    f"Table A.1 ({b}): median FPS of a plane of N triangles (rows) at five resolutions, beside the thesis")
            s.figure(f"fig_5_1_{b}", figures.get(f"fig_5_1_{b}"), f"Figure 5.1 ({b}): triangles against FPS; thesis dashed")
        s.table("table_rays_a1", tables.get("table_rays_a1"),
                "Planes, every cell: median frame time, spread (IQR as % of the median), FPS and million rays/s")
        secs.append(s)

        s = Section("5.2 Objects: Table A.2, Table 5.1, Figures 5.2 to 5.4", "objects")
        a2 = run.summary[run.summary.experiment == A2] if "experiment" in run.summary.columns else run.summary
        objs = ", ".join(f"{sc} ({int(t):,} triangles)" for sc, t in
                         a2.drop_duplicates("scene")[["scene", "triangles"]].itertuples(index=False)) if len(a2) else ""
        for b in backends:
            s.table(f"table_a2_{b}", tables.get(f"table_a2_{b}"),
                    f"Table A.2 ({b}): median FPS of {objs}, beside the thesis")
        for b in backends:
            s.table(f"table_5_1_{b}", tables.get(f"table_5_1_{b}"),
                    f"Table 5.1 ({b}): FPS and whether the interactive camera is usable (FPS >= {USABLE_FPS:g})")
        s.table("table_rays_a2", tables.get("table_rays_a2"),
                "Objects, every cell: median frame time, spread (IQR as % of the median), FPS and million rays/s")
        s.figure("fig_5_4", figures.get("fig_5_4"), "Figure 5.4: pixels against FPS for the sphere and the cow; thesis dashed")
        for fig, num, scene in (("fig_5_2", "5.2", "sphere"), ("fig_5_3", "5.3", "cow")):
            s.figure(fig, figures.get(fig), f"Figure {num}: the {scene} at {_and(render_resolutions(run.path, scene))}")
        s.p("The thesis's own renders (its Figures 5.2 and 5.3) are images of its PDF that the text we have "
            "does not hold; its measured figures, which it does hold, are in the tables and plots above.")
        secs.append(s)

        s = Section("6 The FLOP budget", "flops")
        s.p(f"Brute force at 1920x1080 with the cow: pixels x triangles primary tests plus hits x triangles shadow "
            f"tests. The thesis counted {flops.THESIS_TESTS:,} tests at {flops.THESIS_FLOPS_PER_TEST} FLOPs against "
            f"the GTX 1060's {flops.THESIS_PEAK_GFLOPS:,.0f} GFLOP/s: {flops.THESIS_FPS_BOUND} FPS at best. Our camera "
            f"gives our own hit count. With the BVH the bound comes from the measured counters at "
            f"{flops.SLAB_FLOPS} FLOPs a box test and {flops.MT_FLOPS} a triangle test (counted from the code).")
        fb = tables.get("flop_budget")
        s.table("flop_budget", fb, "FLOP budget: FPS bounds from peak FP32, and measured FPS as a fraction of the BVH bound")
        s.figure("fig_flop_budget", figures.get("fig_flop_budget"), "FLOP budget (log scale)")
        if fb is None:
            s.p(f"Not measured in this run (experiment {FLOP_BUDGET}).")
        secs.append(s)

        s = Section("3.3.2 Block size", "block")
        bs = tables.get("table_block_size")
        s.table("table_block_size", bs, f"Block shapes: {block_frame(run.summary)} (the thesis found 16x16x1 best)")
        s.figure("fig_block_size", figures.get("fig_block_size"), "Frame time per block shape")
        if bs is None:
            why = [n for n in notes if n.startswith(BLOCK_SIZE)]
            s.p("Not measured: " + "; ".join(why) if why else "Not measured in this run.")
        secs.append(s)
        return secs


# ---------------------------------------------------------------- the headline

HEADLINE_SCENE, HEADLINE_RES = "cow", "1024x768"  # the thesis's one number: Table A.2's cow at 1024x768


def _n(x: float) -> str:
    """A figure as a reader takes it in: 15,038 / 26.2 / 2.11."""
    return f"{x:,.0f}" if abs(x) >= 100 else f"{x:.1f}" if abs(x) >= 10 else f"{x:.3g}"


def _where(run, kind: str) -> str:
    """The device a backend of this kind ran on, from the run's metadata."""
    m = run.meta.get("machine") or {}
    if kind == "gpu":
        return (m.get("gpu") or {}).get("gpu") or "GPU"
    cpu = (m.get("host") or {}).get("cpu_model") or m.get("cpu") or "CPU"
    return f"{cpu}, {m.get('cores')} cores" if m.get("cores") else cpu


def _cell_fps(summary: pd.DataFrame, scene: str, res: str) -> pd.DataFrame:
    """Per backend: median FPS of (scene, res) and the FPS at the frame times' quartiles, over
    every timed experiment that measured it (the thesis's a2-objects first)."""
    w, h = (int(x) for x in res.split("x"))
    s = summary[(summary.scene == scene) & (summary.width == w) & (summary.height == h)]
    if s.empty:
        return s
    s = s.assign(_a2=s.experiment != A2).sort_values(["_a2"], kind="stable").drop_duplicates("backend")
    return s.assign(fps_low=1e3 / s.frame_ms_q3, fps_high=1e3 / s.frame_ms_q1)


def headline(run) -> Section | None:
    """The numbers a reader came for, first: the thesis's FPS for the cow at 1024x768 and ours per
    backend, the ratio, the same for the run's largest scene, and GPU against CPU. Every figure and
    name is the run's (a run without the cow at 1024x768 says which frame stands in)."""
    summary = run.summary
    if summary.empty or "scene" not in summary.columns:
        return None
    kinds_of = run.samples.drop_duplicates("backend").set_index("backend")["kind"].to_dict() \
        if "kind" in run.samples.columns else {}
    th = thesis_tables()
    thesis_cow = float(th["a2"].loc[HEADLINE_RES, f"{HEADLINE_SCENE}_fps"]) if "a2" in th else None
    s = Section("Headline", "headline", lead=True)
    rows, said = [], []

    def frame_of(scene):
        have = summary[summary.scene == scene]
        if have.empty:
            return None
        res = sorted({f"{w}x{h}" for w, h in zip(have.width, have.height)}, key=_pixels)
        return HEADLINE_RES if HEADLINE_RES in res else res[-1]

    cow_res = frame_of(HEADLINE_SCENE)
    biggest = summary.sort_values("triangles", kind="stable").iloc[-1]
    big_scene, big_tris = str(biggest.scene), int(biggest.triangles)
    big_res = frame_of(big_scene)
    thesis_big = None
    if "a1" in th and big_scene.startswith("plane:") and big_tris in th["a1"].index and big_res in th["a1"].columns:
        thesis_big = float(th["a1"].loc[big_tris, big_res])
    cow = _cell_fps(summary, HEADLINE_SCENE, cow_res) if cow_res else pd.DataFrame()
    big = _cell_fps(summary, big_scene, big_res) if big_res else pd.DataFrame()
    for b in dict.fromkeys(list(cow.backend if len(cow) else []) + list(big.backend if len(big) else [])):
        kind = kinds_of.get(b, "?")
        row = {"backend": b, "device": f"{kind.upper()}: {_where(run, kind)}"}
        same = big_scene == HEADLINE_SCENE and big_res == cow_res  # the cow is the run's largest scene
        for tag, d, res, ref in (("cow", cow, cow_res, thesis_cow if cow_res == HEADLINE_RES else None),
                                 *([] if same else [("largest", big, big_res, thesis_big)])):
            r = d[d.backend == b] if len(d) else d
            if len(r):
                r = r.iloc[0]
                row[f"{tag} FPS"] = float(r.fps)
                row[f"{tag} FPS IQR"] = f"{_n(r.fps_low)}-{_n(r.fps_high)}"
                row[f"{tag} x thesis"] = float(r.fps) / ref if ref else None
        rows.append(row)
    if not rows:
        return None
    t = pd.DataFrame(rows)
    if "cow FPS" in t.columns:
        t = t.sort_values("cow FPS", ascending=False, kind="stable")
    t = t.rename(columns={"cow FPS": f"{HEADLINE_SCENE} {cow_res} FPS", "cow FPS IQR": f"{HEADLINE_SCENE} {cow_res} IQR",
                          "cow x thesis": "x thesis",
                          "largest FPS": f"{big_scene} {big_res} FPS", "largest FPS IQR": f"{big_scene} {big_res} IQR",
                          "largest x thesis": f"{big_scene} x thesis"})
    t = t.dropna(axis=1, how="all")
    if thesis_cow is not None and len(cow):
        best = cow.sort_values("fps").iloc[-1]
        if cow_res == HEADLINE_RES:
            said.append(f"The thesis: {thesis_cow:g} FPS for the cow at {HEADLINE_RES} on its {THESIS_GPU} (Table A.2). "
                        f"This run: {_n(best.fps)} FPS with {best.backend} ({_where(run, kinds_of.get(best.backend, '?'))}), "
                        f"x{_n(best.fps / thesis_cow)} the thesis.")
        else:
            said.append(f"The thesis's number is the cow at {HEADLINE_RES} ({thesis_cow:g} FPS on its {THESIS_GPU}); "
                        f"this run has the cow only up to {cow_res}, where {best.backend} reaches {_n(best.fps)} FPS.")
    elif not len(cow):
        said.append(f"This run has no cow frame (the thesis's headline frame, the cow at {HEADLINE_RES}).")
    if len(big) and big_scene != HEADLINE_SCENE:
        b = big.sort_values("fps").iloc[-1]
        said.append(f"The run's largest scene, {big_scene} ({big_tris:,} triangles) at {big_res}: "
                    f"{_n(b.fps)} FPS with {b.backend}"
                    + (f", x{_n(b.fps / thesis_big)} the thesis's {thesis_big:g}." if thesis_big else "."))
    for tag, d, scene, res in (("cow", cow, HEADLINE_SCENE, cow_res), ("largest", big, big_scene, big_res)):
        if not len(d) or (tag == "largest" and scene == HEADLINE_SCENE):
            continue
        k = d.backend.map(lambda x: kinds_of.get(x))
        g, c = d[k == "gpu"], d[k == "cpu"]
        if len(g) and len(c):
            bg, bc = g.sort_values("fps").iloc[-1], c.sort_values("fps").iloc[-1]
            said.append(f"GPU against CPU on {scene} at {res}: {bg.backend} {_n(bg.fps)} FPS against "
                        f"{bc.backend} {_n(bc.fps)} FPS, x{_n(bg.fps / bc.fps)}.")
        elif tag == "cow":
            said.append("GPU against CPU: " + ("no GPU backend ran in this run (CPU only)." if not len(g)
                                               else "no CPU backend ran in this run."))
    for x in said:
        s.p(x)
    s.table("headline", t, "Headline: median FPS per backend, the frame times' interquartile range as FPS, "
                           "and the ratio to the thesis's GTX 1060")
    return s


# ---------------------------------------------------------------- the thesis's tables

def thesis_dir() -> Path | None:
    """The thesis's CSVs: $RTBENCH_THESIS, else the copy shipped in rtbench/thesis_data."""
    env = os.environ.get(THESIS_DIR_ENV)
    for d in ([Path(env)] if env else []) + [Path(__file__).resolve().parents[1] / "thesis_data"]:
        if (d / "table_a1_planes_fps.csv").is_file():
            return d
    return None


def thesis_tables() -> dict[str, pd.DataFrame]:
    """Table A.1 (index triangles), A.2 (index resolution) and 5.1; empty dict when not found."""
    d = thesis_dir()
    if d is None:
        return {}
    a1 = pd.read_csv(d / "table_a1_planes_fps.csv").set_index("triangles")
    a2 = pd.read_csv(d / "table_a2_objects_fps.csv").set_index("resolution")
    t51 = pd.read_csv(d / "table_5_1_camera.csv").set_index("resolution")
    return {"a1": a1, "a2": a2, "5.1": t51}


def _res(df):
    return df["width"].astype(int).astype(str) + "x" + df["height"].astype(int).astype(str)


def _beside(ours: pd.DataFrame, thesis: pd.DataFrame | None) -> pd.DataFrame:
    """Columns c, 'c thesis', 'c speed-up' for each column c of ours (rows aligned on the index)."""
    cols = {}
    for c in ours.columns:
        cols[c] = ours[c]
        if thesis is not None and c in thesis.columns:
            th = thesis[c].reindex(ours.index)
            cols[f"{c} thesis"] = th
            cols[f"{c} speed-up"] = ours[c] / th
    return pd.DataFrame(cols, index=ours.index)


def table_a1(summary: pd.DataFrame, backend: str, thesis=None) -> pd.DataFrame:
    s = summary[(summary.experiment == A1) & (summary.backend == backend)].copy()
    s["resolution"] = _res(s)
    p = s.pivot_table(index="triangles", columns="resolution", values="fps", aggfunc="median", sort=False)
    p = p[sorted(p.columns, key=_pixels)].sort_index()
    return _beside(p, thesis)


def table_a2(summary: pd.DataFrame, backend: str, thesis=None) -> pd.DataFrame:
    s = summary[(summary.experiment == A2) & (summary.backend == backend)].copy()
    s["resolution"] = _res(s)
    p = s.pivot_table(index="resolution", columns="scene", values="fps", aggfunc="median", sort=False)
    p = p.reindex(sorted(p.index, key=_pixels))
    p.columns = [f"{c}_fps" for c in p.columns]
    out = _beside(p, thesis)
    out.insert(0, "pixels", [_pixels(r) for r in out.index])
    return out


def table_5_1(summary: pd.DataFrame, backend: str, thesis=None) -> pd.DataFrame:
    """Table 5.1: FPS and 'camera usable' (FPS >= 10) at the thesis's three resolutions."""
    a2 = table_a2(summary, backend)
    rows = list(thesis.index) if thesis is not None else ["320x240", "640x480", "1024x768"]
    out = pd.DataFrame(index=pd.Index(rows, name="resolution"))
    for scene in ("sphere", "cow"):
        col = f"{scene}_fps"
        if col not in a2.columns:
            continue
        fps = a2[col].reindex(rows)
        out[col] = fps
        out[f"{scene}_camera_usable"] = np.where(fps.isna(), "", np.where(fps >= USABLE_FPS, "yes", "no"))
        if thesis is not None:
            out[f"{col} thesis"] = thesis[col]
            out[f"{scene}_camera_usable thesis"] = thesis[f"{scene}_camera_usable"]
    return out


def table_rays(summary: pd.DataFrame, experiment: str) -> pd.DataFrame:
    """Per cell: FPS beside rays/s and the spread of the frame times."""
    s = summary[summary.experiment == experiment]
    if s.empty:
        return pd.DataFrame()
    out = pd.DataFrame({
        "backend": s.backend, "scene": s.scene, "triangles": s.triangles, "resolution": _res(s),
        "frames": s.n, "frame_ms": s.frame_ms_median, "spread_pct": s.spread_pct, "fps": s.fps,
        "mrays_per_s": s.rays_per_s / 1e6,
    })
    return out.sort_values(["backend", "triangles", "resolution"], key=lambda c: c.map(_pixels) if c.name == "resolution" else c,
                           kind="stable").reset_index(drop=True)


def table_block_size(summary: pd.DataFrame) -> pd.DataFrame:
    s = summary[summary.experiment == BLOCK_SIZE]
    if s.empty:
        return pd.DataFrame()
    out = s[["backend", "block", "frame_ms_median", "frame_ms_q1", "frame_ms_q3", "fps"]].copy()
    best = out.groupby("backend")["frame_ms_median"].transform("min")
    out["vs_best"] = out["frame_ms_median"] / best
    return out.sort_values(["backend", "frame_ms_median"]).reset_index(drop=True)


def _pixels(res: str) -> int:
    w, h = res.split("x")
    return int(w) * int(h)



# ---------------------------------------------------------------- the thesis's figures

def fig_5_1(summary: pd.DataFrame, backend: str, thesis: pd.DataFrame | None, path: Path) -> Path | None:
    s = summary[(summary.experiment == A1) & (summary.backend == backend)].copy()
    if s.empty:
        return None
    s["resolution"] = s.width.astype(str) + "x" + s.height.astype(str)
    fig, ax = plots.plt.subplots(figsize=(8, 4.8))
    for i, res in enumerate(sorted(s.resolution.unique(), key=plots.res_key)):
        d = s[s.resolution == res].sort_values("triangles")
        color = f"C{i}"
        ax.plot(d.triangles, d.fps, "o-", color=color, label=f"{res} ({backend})")
        plots.band(ax, d.triangles, d, color)
        if thesis is not None and res in thesis.columns:
            t = thesis[res].dropna()
            ax.plot(t.index, t.values, "s--", color=color, alpha=0.6, label=f"{res} (thesis)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("triangles (plane)")
    ax.set_ylabel("FPS (median)")
    ax.set_title(f"Figure 5.1: FPS over triangles, {backend} (solid, {plots.band_label(s)}) and the thesis's "
                 f"GTX 1060 (dashed)", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return plots.save(fig, path)


def fig_5_4(summary: pd.DataFrame, thesis: pd.DataFrame | None, path: Path) -> Path | None:
    s = summary[summary.experiment == A2].copy()
    if s.empty:
        return None
    s["pixels"] = s.width * s.height
    scenes = [sc for sc in ("sphere", "cow") if (s.scene == sc).any()] + \
        [sc for sc in dict.fromkeys(s.scene) if sc not in ("sphere", "cow")]  # the thesis's two first, as measured
    fig, axes = plots.plt.subplots(1, len(scenes), figsize=(5 * len(scenes), 4.2), sharey=True, squeeze=False)
    axes = axes[0]
    for ax, scene in zip(axes, scenes):
        d = s[s.scene == scene]
        for i, b in enumerate(d.backend.unique()):
            e = d[d.backend == b].sort_values("pixels")
            ax.plot(e.pixels, e.fps, "o-", color=f"C{i}", label=b)
            plots.band(ax, e.pixels, e, f"C{i}")
        if thesis is not None and f"{scene}_fps" in thesis.columns:
            ax.plot(thesis["pixels"], thesis[f"{scene}_fps"], "s--", color="k", alpha=0.6, label="thesis (GTX 1060)")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("pixels")
        ax.set_title(f"{scene} ({int(d.triangles.iloc[0]) if len(d) else '?'} triangles)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    axes[0].set_ylabel("FPS (median)")
    fig.suptitle(f"Figure 5.4: FPS over pixels, ours (solid, {plots.band_label(s)}) and the thesis (dashed)")
    return plots.save(fig, path)


def _and(xs: list[str]) -> str:
    xs = list(xs)
    return "" if not xs else xs[0] if len(xs) == 1 else ", ".join(xs[:-1]) + " and " + xs[-1]


def _frames(summary: pd.DataFrame, experiment: str) -> str:
    """'the cow at 1024x768' for an experiment's cells (scenes and resolutions as measured)."""
    s = summary[summary.experiment == experiment] if "experiment" in summary.columns else summary.iloc[0:0]
    if s.empty:
        return ""
    scenes = list(dict.fromkeys(s.scene))
    res = sorted({f"{w}x{h}" for w, h in zip(s.width, s.height)}, key=_pixels)
    return f"the {_and(scenes)} at {_and(res)}"


def block_frame(summary: pd.DataFrame) -> str:
    s = summary[summary.experiment == BLOCK_SIZE] if "experiment" in summary.columns else summary.iloc[0:0]
    return f"{_and(list(dict.fromkeys(s.backend)))} on {_frames(summary, BLOCK_SIZE)}" if len(s) else "not measured"


def render_resolutions(run: Path, scene: str) -> list[str]:
    b = render_backend(run)
    return sorted({f.stem.split("__")[-1] for f in (run / "renders").glob(f"{b}__{scene}__*.png")}, key=_pixels)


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
    files = sorted(files, key=lambda rf: plots.res_key(rf[0]))
    if not files:
        return None
    widths = [int(r.split("x")[0]) for r, _ in files]
    fig, axes = plots.plt.subplots(1, len(files), figsize=(10, 3.4), gridspec_kw={"width_ratios": widths})
    axes = axes if len(files) > 1 else [axes]
    for ax, (r, f) in zip(axes, files):
        ax.imshow(Image.open(f))
        ax.set_title(r, fontsize=9)
        ax.axis("off")
    fig.suptitle(f"Figure {number}: {scene} rendered by {b}")
    return plots.save(fig, path)


def fig_flop_budget(fb: pd.DataFrame, path: Path, measured: str = "") -> Path | None:
    if fb is None or fb.empty:
        return None
    labels = [f"{c}\n[{d}]" for c, d in zip(fb.case, fb.device)]
    colors = ["0.55" if c.startswith("brute") else ("C0" if c.startswith("BVH") else "C3") for c in fb.case]
    fig, ax = plots.plt.subplots(figsize=(9, 0.45 * len(fb) + 1.5))
    y = range(len(fb))[::-1]
    ax.barh(list(y), fb.fps, color=colors)
    for yi, v in zip(y, fb.fps):
        ax.text(v, yi, f" {v:,.3g}", va="center", fontsize=7)
    ax.set_yticks(list(y))
    ax.set_yticklabels(labels, fontsize=7)
    ax.set_xscale("log")
    ax.set_xlabel("FPS: bounds from peak FP32 (the thesis's frame, the cow at 1920x1080), or measured"
                  + (f" ({measured})" if measured else ""))
    ax.set_title("FLOP budget: brute force (grey), with the BVH (blue), measured (red)")
    ax.grid(True, axis="x", which="both", alpha=0.3)
    return plots.save(fig, path)


def fig_block_size(bs: pd.DataFrame, path: Path, what: str = "") -> Path | None:
    if bs is None or bs.empty:
        return None
    fig, ax = plots.plt.subplots(figsize=(8, 4))
    for i, b in enumerate(bs.backend.unique()):
        d = bs[bs.backend == b]
        x = range(len(d))
        err = [d.frame_ms_median - d.frame_ms_q1, d.frame_ms_q3 - d.frame_ms_median]
        ax.bar([xi + 0.4 * i for xi in x], d.frame_ms_median, 0.4, yerr=err, color=f"C{i}", label=b)
        ax.set_xticks(list(x))
        ax.set_xticklabels(d.block, rotation=45)
    ax.set_ylabel("frame ms (median, IQR)")
    ax.set_title(f"Block size: {what or 'the cells measured'} (the thesis found 16x16 best)")
    ax.legend()
    return plots.save(fig, path)
