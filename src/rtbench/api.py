"""Results for programs: a run folder as pandas frames, and the same run exported for other tools.

    import rtbench
    run = rtbench.load_run("results/gpu-full")
    run.samples      # one row per timed frame (samples.csv's columns; `round` with --rounds)
    run.summary      # one row per cell: median, IQR, min, max, rounds, round_spread_pct, fps, rays/s
    run.metadata     # metadata.json as a dict (machine, versions, commits, command lines)
    run.state        # one row per cell: CPU and GPU clocks, power, temperature, throttling (start/end)
    run.tables       # every other table the cells wrote (regression, peers, refine, ...) by name

`rtbench export RUN --format pyperf|csv|json` writes the same for other tools (docs/python-api.md):
pyperf's JSON (one benchmark per cell, one pyperf run per round, values in seconds), so that
`python -m pyperf compare_to a.json b.json` and pyperf's other commands read rtbench runs.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from . import results
from .core.errors import RtbenchError

FORMATS = ("pyperf", "csv", "json")


@dataclass
class RunData:
    path: Path
    metadata: dict
    samples: pd.DataFrame
    summary: pd.DataFrame
    state: pd.DataFrame
    tables: dict = field(default_factory=dict)

    def __repr__(self):
        return (f"RunData({str(self.path)!r}: {len(self.samples)} samples, {len(self.summary)} cells, "
                f"tables {sorted(self.tables)})")


def load_run(path) -> RunData:
    """The run folder ``path`` (what `rtbench run --out` wrote) as pandas frames; raises
    RtbenchError (one line) for a folder that is not a run."""
    from . import machine

    path = results.run_folder(path)
    run = results.Run(path)
    samples = run.samples.copy()
    if not samples.empty and "round" not in samples.columns:
        samples["round"] = 0
    tables = {k: v for k, v in run.frames.items() if k not in ("samples", "summary")}
    return RunData(path, run.meta, samples, run.summary.copy(), machine.state_table(path), tables)


# ---------------------------------------------------------------- export

def cell_name(r) -> str:
    """A cell as one benchmark name: experiment/backend/scene/WxH[/block]."""
    name = f"{r['experiment']}/{r['backend']}/{r['scene']}/{int(r['width'])}x{int(r['height'])}"
    return name + (f"/{r['block']}" if r.get("block") else "")


def _clean(v: str) -> str:
    return " ".join(str(v).split())  # pyperf refuses metadata holding a newline


def to_pyperf(data: RunData) -> dict:
    """pyperf's JSON format 1.0: a suite of benchmarks, each a list of runs of values in seconds.
    A cell is a benchmark, a round a run (pyperf's runs are its independent worker processes, as
    rounds are rtbench's independent measurements), its timed frames the values."""
    s = data.samples
    if s.empty:
        raise RtbenchError(f"{data.path}: holds no timed frames to export")
    m = data.metadata
    mach = m.get("machine") or {}
    host = mach.get("host") or {}
    gpu = mach.get("gpu") or {}
    git = m.get("git") or {}
    suite = {"hostname": mach.get("hostname"), "platform": mach.get("os"),
             "cpu_model_name": host.get("cpu_model") or mach.get("cpu"), "cpu_count": mach.get("cores"),
             "python_version": (m.get("versions") or {}).get("python"), "rtbench_commit": git.get("commit"),
             "rtbench_gpu": gpu.get("gpu"), "rtbench_nvidia_driver": gpu.get("nvidia_driver"),
             "rtbench_command": m.get("command")}
    suite = {k: (_clean(v) if isinstance(v, str) else v) for k, v in suite.items() if v not in (None, "")}
    date = m.get("start") or _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    benchmarks = []
    s = s.assign(block=s["block"].fillna("").astype(str) if "block" in s.columns else "")
    for _, g in s.groupby(results.CELL_KEYS, sort=False):
        first = g.iloc[0]
        runs = []
        for rnd, gr in g.groupby("round", sort=True):
            vals = [float(v) / 1e3 for v in gr["frame_ms"] if pd.notna(v) and math.isfinite(v) and v > 0]
            if vals:
                runs.append({"metadata": {"date": _clean(date), "loops": 1, "rtbench_round": int(rnd)}, "values": vals})
        if runs:
            meta = {"name": cell_name(first), "unit": "second", "rtbench_kind": _clean(first.get("kind", ""))}
            if pd.notna(first.get("triangles")):
                meta["rtbench_triangles"] = int(first["triangles"])
            benchmarks.append({"metadata": meta, "runs": runs})
    return {"version": "1.0", "metadata": suite, "benchmarks": benchmarks}


def _records(df: pd.DataFrame) -> list[dict]:
    out = []
    for r in df.to_dict("records"):
        out.append({k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in r.items()})
    return out


def export(path, fmt: str) -> str:
    """The run at ``path`` as text in ``fmt``: pyperf (pyperf's JSON), csv (samples.csv's rows,
    every round), json (metadata, samples, summary, state and tables as records)."""
    if fmt not in FORMATS:
        raise RtbenchError(f"unknown export format '{fmt}'; valid: {', '.join(FORMATS)}")
    data = load_run(path)
    if fmt == "pyperf":
        return json.dumps(to_pyperf(data), indent=1, default=results._json_default) + "\n"
    if fmt == "csv":
        return data.samples.to_csv(index=False, float_format="%.6g")
    return json.dumps({"path": str(data.path), "metadata": data.metadata, "samples": _records(data.samples),
                       "summary": _records(data.summary), "state": _records(data.state),
                       "tables": {k: _records(v) for k, v in data.tables.items()}},
                      indent=1, default=results._json_default) + "\n"
