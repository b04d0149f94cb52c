"""The ``peers`` kind of experiment (issue 5's `peers` and `scaling`): per cell, the full frame,
the primary rays alone and the shadow rays alone, the build time and the memory the prepared
scene takes.

Listed in rtbench.kinds.REGISTRY as "peers" (protocol: rtbench.kinds.base).

Per repeat: one rendered frame (``frame_ms``, as the ``fps`` kind), one trace of the frame's
primary rays (``primary_ms`` = Hits.trace_ms) and one any-hit query of its shadow rays
(``shadow_ms``). Shadow rays are made once from the backend's own first hits with
rtbench.core.shading, so every backend answers its own frame's queries. ``shadow_ms`` is the
backend's ``last_occluded_ms`` when it sets one after ``occluded()`` (GPU time of the launch),
else the wall time of the call (``shadow_timing`` says which).

Memory: ``mem_bytes`` is what preparing the scene took: for GPU backends device memory in use
after minus before (device-wide, via cupy, allocator caches emptied first: see _gpu_used), for
CPU backends the growth of the resident set (near 0 where the runner built the BVH beforehand:
``bvh_bytes``, the node array's size from the backend's bvh_stats, is given beside it).
Other processes on the same GPU would be noise.
"""

from __future__ import annotations

import gc
import os
import sys
import time

import numpy as np
import pandas as pd

from .. import plots
from ..core import shading
from ..core.camera import frame
from ..section import Section
from .base import Kind, num, per_s, sample_row


POOL_RESERVED, POOL_USED = 5, 7  # cudaMemPoolAttrReservedMemCurrent, cudaMemPoolAttrUsedMemCurrent


def _gpu_used() -> int | None:
    """Device memory in use, device-wide, after handing every allocator's cache back: cupy's
    pool, Dr.Jit's cache, and the device's default stream-ordered pool (Warp's; trimmed, and its
    reserved-but-unused bytes not counted)."""
    gc.collect()
    try:
        if "drjit" in sys.modules:
            sys.modules["drjit"].flush_malloc_cache()
        if "warp" in sys.modules and sys.modules["warp"].context.runtime is not None:
            sys.modules["warp"].synchronize()
    except Exception:  # a peer's package half-initialised: the figure is then only rougher
        pass
    try:
        import cupy

        rt = cupy.cuda.runtime
        cupy.get_default_memory_pool().free_all_blocks()
        rt.deviceSynchronize()
        idle = 0
        try:
            pool = rt.deviceGetDefaultMemPool(cupy.cuda.Device().id)
            rt.memPoolTrimTo(pool, 0)
            idle = int(rt.memPoolGetAttribute(pool, POOL_RESERVED)) - int(rt.memPoolGetAttribute(pool, POOL_USED))
        except Exception:  # no stream-ordered pool here: memGetInfo alone
            pass
        free, total = rt.memGetInfo()
        return int(total - free - idle)
    except Exception:  # no cupy or no GPU: no device figure
        return None


def _rss() -> int:
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return 0


def _prepared_with_memory(ctx):
    """ctx.prepared(), measuring the memory the preparation took (stored in prep.timings)."""
    b = ctx.backend
    if b.name in ctx._prep:
        return ctx._prep[b.name]
    ctx._prep.clear()  # what prepared() does anyway: free the last backend's copy first
    gc.collect()
    gpu = b.kind == "gpu"
    before = _gpu_used() if gpu else _rss()
    prep = ctx.prepared()
    after = _gpu_used() if gpu else _rss()
    if before is not None and after is not None:
        prep.timings["mem_bytes"] = max(0, after - before)
    return prep


def kind_peers(ctx) -> dict:
    """Warm-up, then per repeat: a frame, the primary rays, the shadow rays."""
    c, b = ctx.cell, ctx.backend
    prep = _prepared_with_memory(ctx)
    cam = frame(ctx.scene, c.width, c.height)
    o, d = cam.rays(c.width, c.height)
    h = b.trace(prep, o, d)
    _, so, sd, st, _ = shading.shadow_rays(ctx.scene.triangles, cam.light, ctx.scene.ray_epsilon, o, d, h.t, h.tri)

    def shadow():
        b.last_occluded_ms = None
        t0 = time.perf_counter()
        b.occluded(prep, so, sd, st)
        wall = (time.perf_counter() - t0) * 1e3
        gpu_ms = getattr(b, "last_occluded_ms", None)
        return (float(gpu_ms), "gpu") if gpu_ms is not None else (wall, "wall")

    for _ in range(c.warmup):
        b.render(prep, cam, c.width, c.height)
        b.trace(prep, o, d)
        shadow()
    rows = []
    for r in range(c.repeats):
        fr = b.render(prep, cam, c.width, c.height)
        pm = float(b.trace(prep, o, d).trace_ms)
        sm, how = shadow() if len(so) else (0.0, "none")
        row = sample_row(ctx, prep, r, fr)
        row.update({
            "primary_rays": len(o), "primary_ms": pm, "primary_rays_per_s": per_s(len(o), pm),
            "shadow_only_rays": len(so), "shadow_ms": sm, "shadow_rays_per_s": per_s(len(so), sm),
            "shadow_timing": how, "mem_bytes": prep.timings.get("mem_bytes"),
            "bvh_bytes": (prep.bvh_stats or {}).get("bytes"),
        })
        rows.append(row)
    med = lambda key: float(np.median([x[key] for x in rows])) if rows else None  # noqa: E731
    summary = {
        "experiment": c.experiment, "backend": b.name, "version": _version(b), "kind": b.kind, "scene": c.scene,
        "triangles": ctx.scene.n_triangles, "width": c.width, "height": c.height, "repeats": len(rows),
        "fps": 1e3 / med("frame_ms") if rows and med("frame_ms") > 0 else None, "frame_ms": med("frame_ms"),
        "primary_rays_per_s": per_s(len(o), med("primary_ms")) if rows else None,
        "shadow_rays_per_s": per_s(len(so), med("shadow_ms")) if rows and len(so) else None,
        "shadow_timing": rows[0]["shadow_timing"] if rows else None,
        "build_ms": num(prep.timings, "build_ms"), "upload_ms": num(prep.timings, "upload_ms"),
        "mem_bytes": prep.timings.get("mem_bytes"), "bvh_bytes": (prep.bvh_stats or {}).get("bytes"),
        "sah_cost": (prep.bvh_stats or {}).get("sah_cost"),
    }
    # "samples" feeds samples.csv/summary.csv like the fps kind; the per-cell medians become
    # <experiment>.csv (peers.csv, scaling.csv), written as the cells' own tables.
    return {"samples": rows, c.experiment: [summary]}


def _version(b) -> str:
    """The traversal engine's version for peers.csv (warp 1.19.0 (lbvh), mitsuba/drjit, cupy)."""
    from ..race import versions

    return versions(b)


class Peers(Kind):
    """peers.csv and scaling.csv are the cells' own tables (one row per cell, named after the
    experiment); this kind draws them and says what they are."""

    name = "peers"

    def measure(self, ctx) -> dict:
        return kind_peers(ctx)

    def figures(self, run, tables, out) -> dict:
        return plots.draw_each({
            "fig_scaling": lambda: fig_scaling(tables.get("scaling"), out / "fig_scaling.png", run.samples),
            "fig_peers": lambda: fig_peers(tables.get("peers"), out / "fig_peers.png", run.samples),
        })

    def sections(self, run, tables, figures) -> list:
        if not (figures.get("fig_peers") or figures.get("fig_scaling")):
            return []
        s = Section("Past the thesis: GPU peers and scaling", "peers")
        said = []
        pe, sc = tables.get("peers"), tables.get("scaling")
        if figures.get("fig_peers"):
            said.append("every GPU backend on the same frames and the same rays (peers.csv)")
        if figures.get("fig_scaling") and sc is not None and len(sc):
            what = [t for c, t in (("build_ms", "build time"), ("frame_ms", "frame time"), ("mem_bytes", "memory"))
                    if c in sc.columns and (pd.to_numeric(sc[c], errors="coerce") > 0).any()]
            said.append(f"{', '.join(what)} from {int(sc.triangles.min()):,} to {int(sc.triangles.max()):,} triangles "
                        f"at {', '.join(_resolutions(sc))} (scaling.csv)")
        s.p(("This run: " + "; and ".join(said) + ". The tables are under More tables.") if said else
            "The tables are under More tables.")
        for line in gpu_features(run, tables):
            s.p(line)
        from .effects import optix_caveat, peer_version

        shown = pe if pe is not None else sc
        if shown is not None and "backend" in shown.columns:
            vs = [f"{b}: {peer_version(run, b)}" for b in dict.fromkeys(shown.backend) if peer_version(run, b)]
            if vs:
                s.p("Versions: " + "; ".join(vs) + ".")
        caveat = optix_caveat(run, shown)
        s.figure("fig_peers", figures.get("fig_peers"), "Peers: full-frame FPS per frame and backend (log scale)"
                 + (f" ({caveat})" if caveat else ""))
        s.figure("fig_scaling", figures.get("fig_scaling"), "Scaling: each measure against triangles (log-log)")
        return [s]


def gpu_features(run, tables) -> list[str]:
    """Which of the GPU's ray-tracing features each GPU backend of the run uses on the run's GPU,
    from what the backends declare (rt_cores, own_bvh) and the GPU's facts in the metadata."""
    from rtbench import tracers

    from .. import machine

    gpu = (run.meta.get("machine") or {}).get("gpu")
    kinds_of = run.samples.drop_duplicates("backend").set_index("backend")["kind"] \
        if "kind" in run.samples.columns and len(run.samples) else pd.Series(dtype=str)
    gpus = [b for b in kinds_of.index if kinds_of[b] == "gpu"]
    if not gpus:
        return []
    has, why = machine.rt_cores(gpu)
    name = (gpu or {}).get("gpu", "this GPU")
    out = [f"On this run's GPU ({name}, {why}): " + ("RT cores are there." if has else
           "no RT cores." if has is False else "whether it has RT cores is not known.")]
    for b in gpus:
        bvh = "its own acceleration structure" if tracers.declared(b, "own_bvh", False) else "rtbench's BVH"
        if tracers.declared(b, "rt_cores", False):
            how = ("hardware traversal on the RT cores" if has else
                   "its software traversal on the SMs (no RT cores to use)" if has is False else
                   "RT cores if the GPU has them, else its software traversal")
        else:
            how = "traversal in CUDA code on the SMs (no RT cores)"
        out.append(f"{b}: {how}, {bvh}.")
    return [out[0] + " " + " ".join(out[1:])]


def _resolutions(df: pd.DataFrame) -> list[str]:
    return [f"{w}x{h}" for w, h in sorted({(int(w), int(h)) for w, h in zip(df.width, df.height)}, key=lambda r: r[0] * r[1])]


def _per_cell(df: pd.DataFrame, col: str) -> pd.DataFrame:
    """A per-cell table with a row per round: the median over the rounds, and their range."""
    keys = [k for k in ("backend", "scene", "triangles", "width", "height") if k in df.columns]
    v = pd.to_numeric(df[col], errors="coerce")
    g = df.assign(_v=v)[v > 0].groupby(keys, sort=False)["_v"]
    return pd.DataFrame({"value": g.median(), "low": g.min(), "high": g.max(), "n": g.count()}).reset_index()


# ---------------------------------------------------------------- figures

def fig_scaling(sc: pd.DataFrame, path: Path, samples: pd.DataFrame | None = None) -> Path | None:
    """Figure 5.1 continued: planes of 8 to 8M triangles (lines) and the models (markers)."""
    if sc is None or sc.empty or not {"backend", "scene", "triangles"} <= set(sc.columns):
        return None
    res = ", ".join(_resolutions(sc))
    panels = [("build_ms", "BVH build ms"), ("frame_ms", f"full frame ms ({res})"), ("mem_bytes", "memory bytes")]
    panels = [(c, t) for c, t in panels if c in sc.columns and (pd.to_numeric(sc[c], errors="coerce") > 0).any()]
    if not panels:
        return None
    fig, axes = plots.plt.subplots(1, len(panels), figsize=(5 * len(panels), 4.2), squeeze=False)
    banded = False
    for ax, (col, title) in zip(axes[0], panels):
        cells = _per_cell(sc, col)
        if col == "frame_ms" and samples is not None and not samples.empty:  # frames' IQR, every round
            q = samples[samples.experiment.isin(set(sc.experiment))] if "experiment" in sc.columns else samples
            q = q.groupby(["backend", "scene"], sort=False)["frame_ms"].quantile([0.25, 0.75]).unstack()
            if len(q):
                q = q.rename(columns={0.25: "low_q", 0.75: "high_q"}).reset_index()
                cells = cells.merge(q, on=["backend", "scene"], how="left")
                cells["low"], cells["high"] = cells["low_q"].fillna(cells["low"]), cells["high_q"].fillna(cells["high"])
        planes = cells.scene.str.startswith("plane:")
        for i, b in enumerate(sc.backend.unique()):
            d = cells[(cells.backend == b) & planes].sort_values("triangles")
            m = cells[(cells.backend == b) & ~planes]
            ax.plot(d.triangles, d.value, "-o", color=f"C{i}", ms=3, label=b)
            if ((d.high - d.low) > 0).any():
                ax.fill_between(d.triangles, d.low, d.high, color=f"C{i}", alpha=0.18, lw=0)
                banded = True
            ax.errorbar(m.triangles, m.value, yerr=[(m.value - m.low).clip(lower=0), (m.high - m.value).clip(lower=0)],
                        fmt="s", color=f"C{i}",
                        ms=5, mfc="none", capsize=2)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("triangles (planes: lines; models: squares)")
        ax.set_title(title)
        ax.grid(True, which="both", alpha=0.3)
    axes[0][0].legend(fontsize=8)
    band = " (bands: frame times' IQR; build and memory: range over the rounds)" if banded else ""
    fig.suptitle(f"Scaling: Figure 5.1 continued to {int(sc.triangles.max()):,} triangles{band}", y=1.03)
    return plots.save(fig, path)


def fig_peers(pe: pd.DataFrame, path: Path, samples: pd.DataFrame | None = None) -> Path | None:
    """Full-frame FPS per frame (scene at resolution), a bar per GPU backend."""
    if pe is None or pe.empty or not {"backend", "scene", "width", "height", "fps"} <= set(pe.columns):
        return None
    pe = pe.assign(frame=pe.scene + "\n" + pe.width.astype(str) + "x" + pe.height.astype(str))
    if samples is not None and not samples.empty and "experiment" in pe.columns:  # frames' IQR, every round
        q = samples[samples.experiment.isin(set(pe.experiment))]
        q = q.assign(frame=q.scene + "\n" + q.width.astype(str) + "x" + q.height.astype(str))
        q = q.groupby(["backend", "frame"])["frame_ms"].quantile([0.25, 0.5, 0.75]).unstack()
    else:
        q = None
    pe = pe.groupby(["backend", "frame", "scene", "width"], as_index=False, sort=False)["fps"].median()
    frames = list(dict.fromkeys(pe.sort_values(["scene", "width"]).frame))
    backends = list(pe.backend.unique())
    w = 0.8 / max(1, len(backends))
    fig, ax = plots.plt.subplots(figsize=(max(8, 1.3 * len(frames)), 4.5))
    for i, b in enumerate(backends):
        d = pe[pe.backend == b].set_index("frame").reindex(frames)
        err = None
        if q is not None and b in q.index.get_level_values(0):
            qb = q.loc[b].reindex(frames)
            err = [(d.fps - 1e3 / qb[0.75]).clip(lower=0).fillna(0), (1e3 / qb[0.25] - d.fps).clip(lower=0).fillna(0)]
        ax.bar([x + i * w for x in range(len(frames))], d.fps, w, color=f"C{i}", label=b, yerr=err, capsize=2)
    ax.set_xticks([x + 0.4 - w / 2 for x in range(len(frames))])
    ax.set_xticklabels(frames, fontsize=8)
    ax.set_yscale("log")
    ax.set_ylabel("full-frame FPS (median)")
    ax.set_title("Peers: every GPU backend on the same frames and rays" + (" (bars: frame times' IQR)" if q is not None else ""))
    ax.grid(True, axis="y", which="both", alpha=0.3)
    ax.legend(fontsize=8)
    return plots.save(fig, path)
