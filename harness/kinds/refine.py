"""The ``refine`` kind (experiments/refine.toml, chapter 6's outlook): coarse to fine on the cell's
backend, scene and resolution against the same backend's full frame (rtbench.core.refine):
rays, time and PSNR per step, one refine.csv row each.
"""

from __future__ import annotations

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
