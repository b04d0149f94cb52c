"""The ``effects`` kind (experiments/effects.toml, issue 17): chapter 2's effects past hard shadows
(rtbench.core.effects) on the cell's backend, scene and resolution, one case at a time (CASES):

  effects.csv       one row per case: FPS (median of the timed frames; GPU time on the GPU
                    backends' device pipeline, wall time through the host pipeline), rays per frame,
                    the image's PSNR against Embree's, passed (every ray type and the image);
                    own_frame_fps (case 'shadows'): the backend's own render() of today's frame
  effects_rays.csv  one row per case and ray type: rays per frame, Mrays/s of the backend and of
                    Embree on that type's rays as Embree's frame made them (one trace of them all:
                    GPU time of the trace kernel on the GPU), the agreement with Embree's answers

  effects_race.csv  the race (rtbench.race), GPU backends that trace device arrays
                    (``device_trace``): one row per case, ray type and backend: that type's rays of
                    Embree's frame, uploaded once and traced in place (trace_device /
                    occluded_device), GPU ms (median of the repeats after warm-up, min, max) by
                    the backend's own CUDA events, the whole call's ms, Grays/s, the agreement,
                    the traversal engine's version; `cuda`'s megakernel frame beside it (ray type
                    "frame (megakernel)": rtbench's own best frame, never a peer ratio)

and each case's image as RUN/effects/BACKEND__SCENE__CASE__WxH.png.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from .. import plots
from ..section import Section
from .base import Kind, per_s

# name -> (effects, spp, depth, material or None: chosen by the effects). The targets of issue 17
# are 'ao' and 'diffuse' (16 spp, bunny+floor 1920x1080) and 'glass-on-mirror' (depth 4, 1024x768).
CASES = {
    "shadows": ("shadows", 1, 0, None),
    "soft-shadows": ("soft-shadows", 16, 0, None),
    "reflection": ("reflection,shadows", 1, 4, None),
    "refraction": ("refraction,shadows", 1, 4, None),
    "glass-on-mirror": ("reflection,refraction,shadows", 1, 4, "glass,mirror"),
    "ao": ("ao", 16, 0, None),
    "diffuse": ("diffuse", 16, 0, None),
    "all": ("reflection,refraction,soft-shadows,ao,diffuse", 4, 4, None),
}


def case_settings(case: str):
    from ..core import effects

    eff, spp, depth, mat = CASES[case]
    return effects.settings(eff, spp=spp, depth=depth, material=mat)


class Effects(Kind):
    name = "effects"
    cost = 12.0

    def measure(self, ctx) -> dict:
        from ..cells import file_part
        from ..core import effects
        from ..core.camera import frame
        from ..core.compare import _grouped, effects_failures
        from ..core.imageio import save_png
        from ..core.shading import psnr

        c, b = ctx.cell, ctx.backend
        prep = ctx.prepared()
        cam = frame(ctx.scene, c.width, c.height)
        ref = ctx.reference()
        rows, ray_rows, race_rows = [], [], []
        folder = ctx.out / "effects"
        folder.mkdir(exist_ok=True)
        for case in CASES:
            s = case_settings(case)
            # Embree's frame and its rays, once per scene and resolution (every backend's cells of
            # them come one after the other); only the latest scene and resolution are kept
            memo = ctx._memo.get("effects-ref")
            if memo is None or memo["at"] != (c.scene, c.width, c.height):
                memo = ctx._memo["effects-ref"] = {"at": (c.scene, c.width, c.height), "cases": {},
                                                   "prep": prep if ref.name == b.name else ref.prepare(ctx.scene)}
            rprep = memo["prep"]
            if case not in memo["cases"]:
                r = effects.render_frame(ref, rprep, cam, c.width, c.height, s, record=True)
                memo["cases"][case] = (r["image"], _grouped(r["records"]))
            ref_img, groups = memo["cases"][case]
            for _ in range(max(1, c.warmup)):
                effects.render_frame(b, prep, cam, c.width, c.height, s)
            frames = [effects.render_frame(b, prep, cam, c.width, c.height, s) for _ in range(max(1, c.repeats))]
            ms = sorted(f["frame_ms"] for f in frames)
            fr = frames[-1]
            # a backend with several declared effects modes (cuda: wavefront, megakernel): the
            # others' frame times too, on the same prepared scene; the row's own is its default's
            by_mode = {}
            for mode in getattr(type(b), "effects_modes", ()):
                if mode != getattr(b, "effects_mode", None):
                    alt = type(b)(effects_mode=mode)
                    for _ in range(max(1, c.warmup)):
                        effects.render_frame(alt, prep, cam, c.width, c.height, s)
                    by_mode[f"fps_{mode}"] = 1e3 / float(np.median(
                        [effects.render_frame(alt, prep, cam, c.width, c.height, s)["frame_ms"]
                         for _ in range(max(1, c.repeats))]))
            save_png(folder / f"{b.name}__{file_part(c.scene)}__{case}__{c.width}x{c.height}.png", fr["image"])
            ob, orf = effects.HostOps(b, prep), effects.HostOps(ref, rprep)
            per = {}
            for kind, g in groups.items():
                n = len(g["o"])
                row = {"rays": n}
                if kind in effects.ANY_HIT_TYPES:
                    occ, t_ms = ob.occluded(g["o"], g["d"], g["tmax"])
                    _, r_ms = orf.occluded(g["o"], g["d"], g["tmax"])
                    row["occlusion_agreement"] = float((occ == g["occluded"]).mean()) if n else 1.0
                else:
                    from types import SimpleNamespace

                    from ..core.compare import agreement

                    t, tri, t_ms = ob.trace(g["o"], g["d"], g["tmax"])
                    _, _, r_ms = orf.trace(g["o"], g["d"], g["tmax"])
                    a = agreement(SimpleNamespace(t=g["t"], tri=g["tri"]), SimpleNamespace(t=t, tri=tri))
                    row.update(hit_agreement=a["hit_agreement"], t_rel_err_p99=a["t_rel_err_p99"])
                row.update(backend_rays_per_s=per_s(n, t_ms), reference_rays_per_s=per_s(n, r_ms), trace_ms=t_ms)
                per[kind] = row
            native = None
            if case == "shadows":  # the backend's own frame of today's shading (the floor in the model's albedo), for scale
                b.render(prep, cam, c.width, c.height)
                nat = sorted(b.render(prep, cam, c.width, c.height).timings["frame_ms"] for _ in range(max(1, c.repeats)))
                native = 1e3 / float(np.median(nat)) if np.median(nat) > 0 else None
            p = psnr(ref_img, fr["image"])
            check = {"per_ray_type": per, "image_psnr_db": p if np.isfinite(p) else None}
            fails = effects_failures(check)
            med = float(np.median(ms))
            base = {"experiment": c.experiment, "backend": b.name, "scene": c.scene,
                    "triangles": ctx.scene.n_triangles, "width": c.width, "height": c.height, "case": case,
                    "effects": ",".join(sorted(s.effects, key=effects.EFFECTS.index)), "spp": s.spp,
                    "depth": s.depth, "material": f"{s.material},{s.floor_material}"}
            rays = int(sum(fr["rays"].values()))
            rows.append({**base, "frame_ms": med, "frame_ms_min": ms[0], "frame_ms_max": ms[-1],
                         "fps": 1e3 / med if med > 0 else None, "rays": rays, "rays_per_s": per_s(rays, med),
                         "timing": "gpu" if b.effects_device and b.kind == "gpu" else "wall",
                         "image_psnr_db": check["image_psnr_db"], "passed": not fails,
                         "failures": "; ".join(fails), "frames": len(ms), "own_frame_fps": native,
                         "effects_mode": getattr(b, "effects_mode", None), **by_mode})
            for kind in [k for k in effects.RAY_TYPES if k in per]:
                ray_rows.append({**base, "ray_type": kind, **per[kind], "rays_per_frame": fr["rays"].get(kind, 0)})
            race_rows += race_cell(ctx, prep, groups, base, ms, fr)
        out = {"effects": rows, "effects_rays": ray_rows}
        if race_rows:
            out["effects_race"] = race_rows
        return out

    def failed(self, frames) -> list[str]:
        t = frames.get("effects")
        if t is None or t.empty:
            return []
        return [f"{r.experiment}: {r.backend} {r.scene} {r.width}x{r.height} {r.case}: {r.failures}"
                for r in t.itertuples() if not bool(r.passed)]

    def tables(self, run) -> dict:
        fx, rays = run.frames.get("effects"), run.frames.get("effects_rays")
        if fx is None or fx.empty or rays is None or rays.empty:
            return {}
        g = rays.assign(grays_per_s=rays.backend_rays_per_s / 1e9)
        wide = g.pivot_table(index=["backend", "scene", "width", "height", "case"], columns="ray_type",
                             values="grays_per_s", aggfunc="median").reset_index()
        keep = fx[["backend", "scene", "width", "height", "case", "fps", "rays", "image_psnr_db", "passed"]]
        table = keep.merge(wide, on=["backend", "scene", "width", "height", "case"], how="left")
        table.insert(1, "version", [peer_version(run, b) for b in table.backend])
        out = {"table_effects": table}
        rt = race_table(run.frames.get("effects_race"))
        if rt is not None:
            out["table_race"] = rt
        return out

    def figures(self, run, tables, out) -> dict:
        return plots.draw_each({
            "fig_effects_rays": lambda: fig_rays(tables.get("effects_rays"), out / "fig_effects_rays.png"),
            "fig_effects_images": lambda: fig_images(run.path / "effects", tables.get("effects"),
                                                     out / "fig_effects_images.png"),
        })

    def sections(self, run, tables, figures) -> list:
        t = tables.get("table_effects")
        if t is None or t.empty:
            return []
        s = Section("Beyond the thesis: chapter 2's effects", "effects")
        fx = tables.get("effects")
        bad = int((~fx.passed.astype(bool)).sum()) if fx is not None else 0
        s.p("Chapter 2 explains reflection, refraction and soft shadows, then turns them off: \"only hard "
            "shadows and no reflection or refraction were computed, since the performance was not sufficient "
            "even without these features\" (chapter 5). Here they are on (rtbench.core.effects): soft shadows "
            "from a square light, Whitted reflection and refraction (Snell, Schlick's Fresnel) to depth 4, "
            "ambient occlusion (radius 10% of the scene diagonal) and one path-traced diffuse bounce, every "
            "random number from one counter hash of (pixel, sample, bounce, seed), so every backend traces "
            "the same rays. FPS: the median frame (GPU time where the backend runs the effects on its "
            "device, else wall time through the host pipeline). Grays/s per ray type: the backend tracing "
            "that type's rays as Embree's frame made them, all of a frame's in one call (GPU time of the "
            f"trace kernel on the GPU). {len(fx) if fx is not None else 0} cases checked against Embree per ray type "
            f"and by the image (PSNR >= 50 dB): {bad} failed.")
        show = t.copy()
        for col in show.columns:
            if show[col].dtype.kind == "f":
                show[col] = show[col].round(3)
        caveat = optix_caveat(run, fx)
        s.table("table_effects", show, "FPS, rays per frame, image PSNR against Embree and Grays/s by ray type"
                + (f" ({caveat})" if caveat else ""))
        rt = tables.get("table_race")
        if rt is not None and not rt.empty:
            s.p("The race: traversal engines on identical rays. Each ray type's rays of Embree's frame are "
                "uploaded once and traced in place by each GPU backend (trace_device / occluded_device: device "
                "arrays in and out, no host copy; cuda and warp time their gated launch with CUDA events, OptiX "
                "through Dr.Jit's kernel history, which uses CUDA events too). Grays/s is the median of the "
                "repeats; cuda/PEER is cuda's rate over the peer's on the same set. `cuda`'s megakernel frame "
                "(every ray type in one launch, ray type 'frame (megakernel)') is rtbench's own best frame, "
                "beside the race, never a peer ratio." + (f" {caveat}." if caveat else ""))
            rs = rt.copy()
            for col in rs.columns:
                if rs[col].dtype.kind == "f":
                    rs[col] = rs[col].round(3)
            s.table("table_race", rs, "Grays/s by ray type: every GPU backend on the same rays, in place on the "
                    "device (GPU ms median; cuda's megakernel frame beside)" + (f" ({caveat})" if caveat else ""))
        s.figure("fig_effects_rays", figures.get("fig_effects_rays"), "Grays/s by ray type, per backend"
                 + (f" ({caveat})" if caveat else ""))
        s.figure("fig_effects_images", figures.get("fig_effects_images"),
                 "The rendered frames side by side: one row per effect, one column per backend")
        return [s]


# ---------------------------------------------------------------- the race

def race_cell(ctx, prep, groups, base, frame_ms, fr) -> list[dict]:
    """effects_race.csv's rows of one case on the cell's backend: Embree's sets of the case by
    ray type on the device, traced in place (rtbench.race), and, for a backend whose frame is
    its megakernel, that frame beside. [] where the backend traces no device arrays (a CPU
    backend) or cupy/the GPU is not here."""
    b, c = ctx.backend, ctx.cell
    if b.kind != "gpu" or not getattr(type(b), "device_trace", False) or not getattr(b, "gpu", True):
        return []
    from ..tracers.cuda import unavailable

    if unavailable() is not None:
        return []
    from .. import race

    version = race.versions(b)
    sets = race.to_device(race.from_groups(groups))
    rows = [{**base, **r, "version": version}
            for r in race.measure(b, prep, sets, warmup=max(1, c.warmup), repeats=max(1, c.repeats))]
    del sets
    if getattr(b, "effects_mode", None) == "mega" and frame_ms:  # the row's frames were the megakernel's
        med = float(np.median(frame_ms))
        n = int(sum(fr["rays"].values()))
        rows.append({**base, "backend": b.name, "ray_type": "frame (megakernel)", "rays": n, "gpu_ms": med,
                     "gpu_ms_min": float(min(frame_ms)), "gpu_ms_max": float(max(frame_ms)), "call_ms": None,
                     "grays_per_s": n / med / 1e6 if med > 0 else None, "repeats": len(frame_ms),
                     "timing": "cuda events (gated launch)", "interop": "in place", "version": version})
    return rows


RACE_KEYS = ["scene", "width", "height", "case", "ray_type"]


def race_table(race: pd.DataFrame | None) -> pd.DataFrame | None:
    """ray type x backend: Grays/s, GPU ms and rays per backend, and cuda/PEER ratios on the same
    sets; the megakernel frame's row carries cuda's alone."""
    if race is None or race.empty:
        return None
    from ..core.effects import RAY_TYPES

    order = {k: i for i, k in enumerate([*RAY_TYPES, "frame (megakernel)"])}
    d = race.copy()
    d["backend"] = [_label(b, v) for b, v in zip(d.backend, d.get("version", [""] * len(d)))]
    wide = d.pivot_table(index=RACE_KEYS, columns="backend", values=["grays_per_s", "gpu_ms"], aggfunc="median")
    wide.columns = [f"{b} {'Grays/s' if v == 'grays_per_s' else 'GPU ms'}" for v, b in wide.columns]
    rays = d.groupby(RACE_KEYS)["rays"].max().rename("rays")
    t = wide.join(rays).reset_index()
    ours = [c for c in t.columns if c == "cuda Grays/s"]
    if ours:
        for col in [c for c in t.columns if c.endswith(" Grays/s") and c != "cuda Grays/s"]:
            peer = col[: -len(" Grays/s")]
            t[f"cuda/{peer.split()[0]}"] = np.where(t.ray_type == "frame (megakernel)", np.nan,
                                                    t["cuda Grays/s"] / t[col])
    t["_o"] = t.ray_type.map(lambda k: order.get(k, 99))
    t = t.sort_values(["scene", "width", "case", "_o"]).drop(columns="_o").reset_index(drop=True)
    first = ["scene", "width", "height", "case", "ray_type", "rays"]
    return t[first + [c for c in t.columns if c not in first]]


def _label(backend: str, version) -> str:
    """'warp 1.19.0 (lbvh)', 'optix (mitsuba 3.9.1, drjit 1.5.0)'; rtbench's own backends by name."""
    from rtbench import tracers

    if not isinstance(version, str) or not version or not tracers.declared(backend, "own_bvh", False):
        return backend  # rtbench's own traversal: its name says it
    return version if version.startswith(backend) else f"{backend} ({version})"


def peer_version(run, backend: str) -> str:
    """The backend's traversal engine and version as the run's metadata recorded it."""
    from ..race import version_label

    return version_label((run.meta.get("backend_info") or {}).get(backend) or {})


def optix_caveat(run, df) -> str | None:
    """The no-RT-cores line, where the run has OptiX figures and its GPU has no RT cores."""
    from .. import machine

    if df is None or "backend" not in df.columns or "optix" not in set(df.backend):
        return None
    return machine.optix_caveat((run.meta.get("machine") or {}).get("gpu"))


# ---------------------------------------------------------------- figures

def _largest(df):
    """The rows of the frame with the most pixels (the most rays: the fullest batches)."""
    px = df.width * df.height
    return df[px == px.max()]


def fig_rays(rays: pd.DataFrame, path: Path) -> Path | None:
    """Grays/s by ray type, a panel per scene (at its largest resolution), a bar per backend;
    each type's rate on the case that traced the most of its rays (small batches time the call)."""
    if rays is None or rays.empty:
        return None
    from ..core.effects import RAY_TYPES

    scenes = sorted(rays.scene.unique())
    fig, axes = plots.plt.subplots(1, len(scenes), figsize=(5.2 * len(scenes), 4), squeeze=False)
    backends = sorted(rays.backend.unique())
    for ax, sc in zip(axes[0], scenes):
        d = _largest(rays[rays.scene == sc])
        types = [k for k in RAY_TYPES if k in set(d.ray_type)]
        x = np.arange(len(types))
        wbar = 0.8 / max(1, len(backends))
        for i, b in enumerate(backends):
            # each type's rate on its fullest batch (the case that traced the most of them)
            g = d[d.backend == b].sort_values("rays").groupby("ray_type").backend_rays_per_s.last() / 1e9
            ax.bar(x + (i - (len(backends) - 1) / 2) * wbar, [g.get(k, np.nan) for k in types], wbar,
                   label=b, color=f"C{i % 10}")
        ax.set_xticks(x)
        ax.set_xticklabels(types, rotation=30, fontsize=8)
        ax.set_yscale("log")
        ax.set_ylabel("Grays/s")
        w, h = int(d.width.iloc[0]), int(d.height.iloc[0])
        ax.set_title(f"{sc} {w}x{h}", fontsize=9)
        ax.grid(True, axis="y", alpha=0.3)
    axes[0][-1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1))
    fig.suptitle("Rays per second by ray type (each type's rays as Embree's frame made them; its fullest case)", y=1.02)
    return plots.save(fig, path)


def fig_images(folder: Path, fx: pd.DataFrame, path: Path) -> Path | None:
    """One row per effect (case), one column per backend: the first scene's frames at the
    smallest resolution measured."""
    if fx is None or fx.empty or not folder.is_dir():
        return None
    from PIL import Image

    from ..cells import file_part

    sc = sorted(fx.scene.unique())[0]
    d = fx[fx.scene == sc]
    px = d.width * d.height
    d = d[px == px.min()]
    w, h = int(d.width.iloc[0]), int(d.height.iloc[0])
    backends = sorted(d.backend.unique())
    cases = [c for c in CASES if c in set(d.case)]
    fig, axes = plots.plt.subplots(len(cases), len(backends), figsize=(2.6 * len(backends), 2.0 * len(cases)),
                                   squeeze=False)
    for i, case in enumerate(cases):
        for j, b in enumerate(backends):
            ax = axes[i][j]
            ax.set_xticks([])
            ax.set_yticks([])
            p = folder / f"{b}__{file_part(sc)}__{case}__{w}x{h}.png"
            if p.is_file():
                ax.imshow(np.asarray(Image.open(p)))
            if i == 0:
                ax.set_title(b, fontsize=8)
            if j == 0:
                ax.set_ylabel(case, fontsize=8)
    fig.suptitle(f"{sc} {w}x{h}: each effect on each backend")
    fig.tight_layout(rect=(0, 0, 1, 0.99))
    return plots.save(fig, path)
