"""The ``fps`` kind: the thesis's own measurement (chapter 5: warm-up frames, then timed frames,
one samples.csv row each) and everything the thesis makes of it, together:

  Table A.1, Figure 5.1      planes of N triangles at five resolutions (experiment a1-planes)
  Table A.2, Table 5.1,
  Figure 5.4, Figures 5.2-5.3  the sphere and the cow over resolutions (a2-objects)
  the FLOP budget            chapter 6's bounds against the measured FPS (flop-budget)
  block size                 section 3.3.2's block shapes (block-size)

The thesis's own figures (its Appendix A, chapter 6; harness/thesis_data) stand beside ours in
every table (columns 'thesis', 'speed-up') and as dashed lines in every plot.
"""

from __future__ import annotations

from ..core.errors import RtbenchError
from .base import Kind, sample_row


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
            for _ in range(c.warmup):
                b.render(prep, cam, c.width, c.height)
            rows = []
            for r in range(c.repeats):
                fr = b.render(prep, cam, c.width, c.height)
                rows.append(sample_row(ctx, prep, r, fr))
            if c.render:
                d = ctx.out / "renders"
                d.mkdir(exist_ok=True)
                save_png(d / f"{b.name}__{file_part(c.scene)}__{c.width}x{c.height}.png", fr.image)
            return {"samples": rows}
        finally:
            if c.block:
                b.block = old_block
