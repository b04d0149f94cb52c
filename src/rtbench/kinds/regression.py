"""The ``regression`` kind (experiments/embree-regression.toml): every backend against Embree,
the reference. One row per cell: rtbench.core.compare's agreement figures (hits, triangles, t,
shadows, image PSNR), the primary-ray speed ratio, and watertightness (rays aimed at shared edges
and vertices that got through, beside Embree's own). A cell below the thresholds fails the run.
"""

from __future__ import annotations

from rtbench.tracers import REFERENCE  # the default reference: a setting, not a behaviour

from ..section import Section
from .base import Kind

SHOWN = ("backend", "scene", "triangles", "width", "height", "hit_agreement", "triangle_agreement", "t_rel_err_p99",
         "shadow_agreement", "image_psnr_db", "image_identical", "speed_ratio", "passed", "failures")


class Regression(Kind):
    name = "regression"
    once = True
    cost = 3.0  # compare traces the frame on the backend and on the reference, and shadows

    def plan_backends(self, spec, backends):
        if REFERENCE not in backends:
            return [], f"skipped, needs the reference backend '{REFERENCE}'"
        bs, _ = super().plan_backends(spec, backends)
        return [b for b in bs if b != REFERENCE], None

    def measure(self, ctx) -> dict:
        from ..core.compare import compare
        from ..core.numerics import leaks

        c = ctx.cell
        ctx._prep.clear()  # compare prepares its own copies
        res = compare(ctx.backend, ctx.reference(), ctx.scene, c.width, c.height, bvh=ctx.bvh, repeats=c.repeats)
        row = {k: v for k, v in res.items() if not k.endswith("_rays_per_s") or k.startswith(("backend", "reference"))}
        row["experiment"] = c.experiment
        row["speed_ratio"] = (res["backend_rays_per_s"] / res["reference_rays_per_s"]
                              if res.get("reference_rays_per_s") else None)
        row["failures"] = "; ".join(res["failures"])
        # watertightness as a measured column (issue 7), once per backend and scene (not per resolution)
        for b, bvh in ((ctx.backend, ctx.bvh), (ctx.reference(), None)):
            key = ("leaks", b.name, c.scene)
            if key not in ctx._memo:
                ctx._memo[key] = leaks(b, b.prepare(ctx.scene, bvh=bvh), ctx.scene)
        row["edge_leaks"], row["edge_rays"] = ctx._memo[("leaks", ctx.backend.name, c.scene)]
        row["ref_edge_leaks"] = ctx._memo[("leaks", ctx.reference().name, c.scene)][0]
        return {"regression": [row]}

    def failed(self, frames) -> list[str]:
        reg = frames.get("regression")
        if reg is None or reg.empty:
            return []
        return [f"{r.experiment}: {r.backend} {r.scene} {r.width}x{r.height}: {r.failures}"
                for r in reg.itertuples() if not r.passed]

    def sections(self, run, tables, figures) -> list:
        s = Section("Embree regression", "regression")
        reg = tables.get("regression")
        if reg is not None and not reg.empty:
            bad = reg[~reg.passed.astype(bool)]
            s.p(f"{len(reg)} comparisons with Embree, {len(bad)} below the thresholds "
                f"(hit agreement, t error p99, shadow agreement, image PSNR)." + (" FAILED." if len(bad) else " All passed."))
            s.table("regression", reg[[c for c in SHOWN if c in reg.columns]],
                    "Every backend against Embree: agreement, and primary-ray speed ratio (backend / Embree)")
            if "edge_leaks" in reg.columns:
                lk = (reg.dropna(subset=["edge_leaks"]).drop_duplicates(["backend", "scene"])
                      [["backend", "scene", "edge_rays", "edge_leaks", "ref_edge_leaks"]])
                s.p("Watertightness: rays aimed exactly at shared edges and vertices (rtbench/numerics.py) that "
                    "got through the surface, per backend, beside Embree's own (ref_edge_leaks). rtbench's "
                    "own tracers (numba, cuda) must show 0; the peers' counts are measured, not fixed.")
                s.table("leaks", lk, "Edge and vertex rays that leaked, per backend and scene")
        else:
            s.p("Not measured in this run (experiment embree-regression).")
        return [s]
