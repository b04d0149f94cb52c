"""Every output of a profile folder, made from its raw/ alone: the tidy CSVs, the figures, the heat
maps, meta.json and summary.md (what `rtbench profile` and the run's profile kind write)."""

from __future__ import annotations

import json
import os
from pathlib import Path

from ..core.errors import RtbenchError
from .summary import heat_stats, summary_markdown
from .tables import frame_totals, write_tables


def write_outputs(out) -> list[str]:
    """Tidy CSVs, figures, heat maps, meta.json and summary.md from out/raw/; returns lines to print."""
    import numpy as np

    from . import plots

    out = Path(out)
    tables = write_tables(out)
    totals = frame_totals(tables)
    plots.plot_all(totals, out)
    meta, heat = {}, {}
    for raw in sorted(p for p in (out / "raw").glob("*") if p.is_dir()):
        if (raw / "target.json").exists():
            meta[raw.name] = json.loads((raw / "target.json").read_text(encoding="utf-8"))
        if (raw / "heat.npz").exists():
            hm = np.load(raw / "heat.npz")["heat"]
            m = meta.get(raw.name, {})
            name = f"heat_{raw.name}.png"
            plots.plot_heatmap(hm, out / name, f"{raw.name}: {m.get('scene', '?')} "
                                               f"{m.get('width', '?')}x{m.get('height', '?')}")
            heat[raw.name] = {**heat_stats(hm), "file": name}
    if not meta:
        raise RtbenchError(f"{out}: nothing profiled yet (no raw/<backend>/ folder)")
    tmp = out / ".meta.json.tmp"
    tmp.write_text(json.dumps({"backends": meta, "heat": heat}, indent=2, default=str), encoding="utf-8")
    os.replace(tmp, out / "meta.json")
    tmp = out / ".summary.md.tmp"
    tmp.write_text(summary_markdown(totals, heat, meta), encoding="utf-8")
    os.replace(tmp, out / "summary.md")
    lines = []
    for b, t in totals.items():
        st = [r for r in t["stalls"] if r["reason"] != "selected"]
        top = f", top stall {st[0]['reason']} {100 * st[0]['share']:.0f}%" if st else ""
        lines.append(f"{b}: {t['duration_ms']:.3f} ms, {t['fp32_gflops']:.0f} GFLOP/s "
                     f"({t['fp32_pct_of_peak']:.2f}% of FP32 peak){top}")
    for b, hs in heat.items():
        lines.append(f"{b}: heat map {hs['file']} (mean {hs['mean']:.1f} nodes + triangles per pixel)")
    return lines
