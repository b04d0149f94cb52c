"""The ``profile`` kind (experiments/profile.toml): ncu on one backend's frame into RUN/profile/,
as `rtbench profile` does (rtbench.profile); one profile.csv row per cell with the kernel time and
FP32 rate. Where ncu is missing the cell says so instead of failing the run. The report's
Profile section shows RUN/profile/ (its CSVs and PNGs), whoever wrote it.
"""

from __future__ import annotations

from ..results import read_csv
from ..section import Section
from .base import Kind


class Profile(Kind):
    name = "profile"
    once = True

    def measure(self, ctx) -> dict:
        from .. import profile as prof
        from ..core.errors import RtbenchError

        c = ctx.cell
        row = {"experiment": c.experiment, "backend": c.backend, "scene": c.scene, "width": c.width, "height": c.height}
        try:
            prof.find_ncu()
        except RtbenchError as e:
            return {"profile": [{**row, "status": f"skipped: {e}"}]}
        out = ctx.out / "profile"
        prof.profile_backend(c.backend, c.scene, c.width, c.height, out / "raw" / c.backend, models=None)
        prof.write_outputs(out)
        totals = prof.frame_totals(prof.build_tables(out)).get(c.backend, {})
        return {"profile": [{**row, "status": "profiled", "kernel_ms": totals.get("duration_ms"),
                             "fp32_gflops": totals.get("fp32_gflops"), "fp32_pct_of_peak": totals.get("fp32_pct_of_peak")}]}

    def sections(self, run, tables, figures) -> list:
        prof = run.path / "profile"
        if not prof.is_dir():
            return []
        s = Section("Profile", "profile", appendix=True)
        for p in sorted(prof.glob("*.csv")):
            s.table(f"profile_{p.stem}", read_csv(p), f"Profile: {p.stem}")
        captions = {"roofline": "Where each profiled frame stands against the GPU: achieved FP32 FLOP/s against "
                                "FLOP per byte moved at DRAM and L2, under the roofs ncu measured in the same run"}
        for p in sorted(prof.glob("*.png"), key=lambda p: (p.stem != "roofline", p.stem)):
            s.figure(f"profile_{p.stem}", p, captions.get(p.stem, f"Profile: {p.stem}"))
        return [s]

