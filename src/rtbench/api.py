"""Results for programs: a run folder as pandas frames, and the same run exported for other tools.

    import rtbench
    run = rtbench.load_run("results/gpu-full")
    run.samples      # one row per timed frame (samples.csv's columns; `round` with --rounds)
    run.summary      # one row per cell: median, IQR, min, max, rounds, round_spread_pct, fps, rays/s
    run.metadata     # metadata.json as a dict (machine, versions, commits, command lines)
    run.state        # one row per cell: CPU and GPU clocks, power, temperature, throttling (start/end)
    run.tables       # every other table the cells wrote (regression, peers, refine, ...) by name

`rtbench export RUN --format pyperf|pytest-benchmark|asv|csv|json` writes the same for other tools
(docs/python-api.md): pyperf's JSON (one benchmark per cell, one pyperf run per round, values in
seconds), so that `python -m pyperf compare_to a.json b.json` and pyperf's other commands read
rtbench runs; pytest-benchmark's JSON (`pytest-benchmark compare`, github-action-benchmark,
Bencher); asv's results folder (`asv publish`). The warm-up frames' times are kept and marked:
pyperf's "warmups", pytest-benchmark's extra_info "warmup_values"; asv has no place for them.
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

FORMATS = ("pyperf", "pytest-benchmark", "asv", "csv", "json")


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
    path = results.run_folder(path)
    run = results.Run(path)
    samples = run.samples.copy()
    if not samples.empty and "round" not in samples.columns:
        samples["round"] = 0
    tables = {k: v for k, v in run.frames.items() if k not in ("samples", "summary")}
    return RunData(path, run.meta, samples, run.summary.copy(), results.state_table(path), tables)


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
        warm = _warmups(data, first)
        for rnd, gr in g.groupby("round", sort=True):
            vals = _seconds(gr["frame_ms"])
            if vals:
                run = {"metadata": {"date": _clean(date), "loops": 1, "rtbench_round": int(rnd)}}
                w = warm.get(int(rnd))
                if w:  # pyperf's own place for warm-up values: (loops, value) pairs, not in its statistics
                    run["warmups"] = [[1, v] for v in w]
                runs.append({**run, "values": vals})
        if runs:
            meta = {"name": cell_name(first), "unit": "second", "rtbench_kind": _clean(first.get("kind", ""))}
            if pd.notna(first.get("triangles")):
                meta["rtbench_triangles"] = int(first["triangles"])
            benchmarks.append({"metadata": meta, "runs": runs})
    return {"version": "1.0", "metadata": suite, "benchmarks": benchmarks}


def _seconds(ms) -> list[float]:
    return [float(v) / 1e3 for v in ms if pd.notna(v) and math.isfinite(v) and v > 0]


def _warmups(data: RunData, cell) -> dict[int, list[float]]:
    """{round: the cell's warm-up frame times in seconds}, from the cells' "warmup" table."""
    w = data.tables.get("warmup")
    if w is None or w.empty:
        return {}
    sel = pd.Series(True, index=w.index)
    for k in ("experiment", "backend", "scene", "width", "height"):
        if k in w.columns:
            sel &= w[k].astype(str) == str(cell[k])
    if "block" in w.columns:
        sel &= w["block"].fillna("").astype(str) == str(cell.get("block") or "")
    g = w[sel]
    if "warmup" in g.columns:
        g = g.sort_values("warmup")
    return {int(r): _seconds(gr["frame_ms"]) for r, gr in g.groupby(g["round"] if "round" in g.columns else 0)}


def _cells(data: RunData):
    """(first row, that cell's samples) per cell, in the run's order."""
    s = data.samples
    if s.empty:
        raise RtbenchError(f"{data.path}: holds no timed frames to export")
    s = s.assign(block=s["block"].fillna("").astype(str) if "block" in s.columns else "")
    for _, g in s.groupby(results.CELL_KEYS, sort=False):
        yield g.iloc[0], g


def _stats(vals: list[float]) -> dict:
    """pytest-benchmark's statistics of values in seconds (its Stats: quartiles by its rule,
    outliers as 'mild;severe' counts)."""
    import statistics

    v = sorted(vals)
    n = len(v)
    mean = statistics.fmean(v)
    sd = statistics.stdev(v) if n > 1 else 0.0
    if n >= 4:  # pytest-benchmark's quartiles: the medians of the halves
        half = n // 2
        q1 = statistics.median(v[:half])
        q3 = statistics.median(v[half + n % 2:])
    else:
        q1, q3 = v[0], v[-1]
    iqr = q3 - q1
    lo = next((x for x in v if x >= q1 - 1.5 * iqr), v[0])
    hi = next((x for x in reversed(v) if x <= q3 + 1.5 * iqr), v[-1])
    iqr_out = sum(1 for x in v if x < q1 - 1.5 * iqr or x > q3 + 1.5 * iqr)
    sd_out = sum(1 for x in v if x < mean - sd or x > mean + sd)
    return {"min": v[0], "max": v[-1], "mean": mean, "stddev": sd, "rounds": n, "median": statistics.median(v),
            "iqr": iqr, "q1": q1, "q3": q3, "iqr_outliers": iqr_out, "stddev_outliers": sd_out,
            "outliers": f"{sd_out};{iqr_out}", "ld15iqr": lo, "hd15iqr": hi,
            "ops": 1.0 / mean if mean else 0.0, "total": sum(v), "iterations": 1, "data": vals}


def _bench_version() -> str:
    try:
        from importlib.metadata import version

        return version("pytest-benchmark")
    except Exception:  # noqa: BLE001  not installed: the format's version it was written against
        return "5.2.3"


def to_pytest_benchmark(data: RunData) -> dict:
    """pytest-benchmark's JSON (its --benchmark-json): one benchmark per cell, its timed frames
    (every round) the rounds of one iteration each, in seconds. The warm-up frames are not in
    the statistics (pytest-benchmark leaves its own warm-up out too): extra_info.warmup_values."""
    m = data.metadata
    mach = m.get("machine") or {}
    git = m.get("git") or {}
    benches = []
    for first, g in _cells(data):
        vals = _seconds(g["frame_ms"])
        if not vals:
            continue
        warm = [v for _, w in sorted(_warmups(data, first).items()) for v in w]
        name = cell_name(first)
        extra = {"rtbench_kind": str(first.get("kind", "")), "rounds": int(g["round"].nunique())}
        if pd.notna(first.get("triangles")):
            extra["triangles"] = int(first["triangles"])
        if warm:
            extra["warmup_values"] = warm
            extra["warmup_note"] = "frames rendered before the timed ones, seconds; not in stats"
        benches.append({"group": str(first["experiment"]), "name": name, "fullname": f"rtbench::{name}",
                        "params": None, "param": None, "extra_info": extra,
                        "options": {"disable_gc": False, "timer": "rtbench frame_ms", "min_rounds": len(vals),
                                    "max_time": 0, "min_time": 0, "warmup": len(warm) or False},
                        "stats": _stats(vals)})
    date = m.get("start") or _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    return {
        "machine_info": {"node": mach.get("hostname") or "", "processor": mach.get("cpu") or "",
                         "machine": "", "python_compiler": "", "python_implementation": "CPython",
                         "python_implementation_version": (m.get("versions") or {}).get("python", ""),
                         "python_version": (m.get("versions") or {}).get("python", ""), "python_build": [],
                         "release": "", "system": mach.get("os") or "", "cpu": {"brand_raw": mach.get("cpu") or "",
                                                                               "count": mach.get("cores")},
                         "gpu": (mach.get("gpu") or {}).get("gpu")},
        "commit_info": {"id": git.get("commit") or "", "dirty": bool(git.get("dirty")), "project": "rtbench",
                        "branch": "", "time": date},
        "benchmarks": benches, "datetime": date, "version": _bench_version()}


def write_asv(data: RunData, out) -> list[Path]:
    """asv's results folder (api 2): OUT/benchmarks.json, OUT/MACHINE/machine.json and
    OUT/MACHINE/COMMIT8-rtbench.json, one time benchmark per cell: its median, quartiles and every
    timed frame as samples (seconds). Merged into what OUT already holds. asv stores no warm-up
    values. Needs the run's commit (asv files results by commit)."""
    m = data.metadata
    git = m.get("git") or {}
    commit = git.get("commit")
    if not commit:
        raise RtbenchError(f"{data.path}: its metadata names no commit (asv files results by commit); "
                           "set RTBENCH_COMMIT when running, or use another format")
    mach = m.get("machine") or {}
    machine = "".join(ch if ch.isalnum() or ch in "-_." else "-" for ch in str(mach.get("hostname") or "rtbench"))
    out = Path(out)
    (out / machine).mkdir(parents=True, exist_ok=True)
    py = (m.get("versions") or {}).get("python", "")
    params = {"machine": machine, "python": py, "arch": "", "cpu": mach.get("cpu") or "", "os": mach.get("os") or "",
              "num_cpu": str(mach.get("cores") or ""), "ram": ""}
    start = m.get("start")
    try:
        ms = int(_dt.datetime.fromisoformat(start).timestamp() * 1000) if start else 0
    except ValueError:
        ms = 0
    res, benches = {}, {}
    for first, g in _cells(data):
        vals = _seconds(g["frame_ms"])
        if not vals:
            continue
        name = "rtbench." + cell_name(first).replace("/", ".")
        st = _stats(vals)
        res[name] = [[st["median"]], [], "rtbench", ms, None, None, None, [st["q1"]], [st["q3"]], [1],
                     [len(vals)], [vals]]
        benches[name] = {"code": "", "name": name, "param_names": [], "params": [], "timeout": 0, "type": "time",
                         "unit": "seconds", "version": "rtbench", "number": 1, "repeat": len(vals),
                         "min_run_count": 1, "warmup_time": 0, "rounds": 1, "sample_time": 0}
    columns = ["result", "params", "version", "started_at", "duration", "stats_ci_99_a", "stats_ci_99_b",
               "stats_q_25", "stats_q_75", "stats_number", "stats_repeat", "samples"]
    env = f"rtbench-py{py}"
    written = []

    def put(p: Path, obj):
        results.atomic_write(p, json.dumps(obj, indent=1, default=results._json_default) + "\n")
        written.append(p)

    put(out / machine / "machine.json", {**{k: v for k, v in params.items() if k != "python"}, "version": 1})
    put(out / machine / f"{commit[:8]}-{env}.json",
        {"commit_hash": commit, "env_name": env, "date": ms, "params": params, "python": py, "requirements": {},
         "env_vars": {}, "result_columns": columns, "results": res, "durations": {}, "version": 2})
    try:
        old = json.loads((out / "benchmarks.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        old = {}
    put(out / "benchmarks.json", {**{k: v for k, v in old.items() if k != "version"}, **benches, "version": 2})
    return written


def _records(df: pd.DataFrame) -> list[dict]:
    out = []
    for r in df.to_dict("records"):
        out.append({k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in r.items()})
    return out


def export(path, fmt: str, out_dir=None) -> str:
    """The run at ``path`` as text in ``fmt``: pyperf (pyperf's JSON), pytest-benchmark (its JSON),
    csv (samples.csv's rows, every round), json (metadata, samples, summary, state and tables as
    records). asv: the files are written into the folder ``out_dir`` (asv's results folder) and
    the text returned lists them."""
    if fmt not in FORMATS:
        raise RtbenchError(f"unknown export format '{fmt}'; valid: {', '.join(FORMATS)}")
    if fmt == "asv" and not out_dir:
        raise RtbenchError("--format asv writes a folder (asv's results layout): give it with --out")
    data = load_run(path)
    if fmt == "pyperf":
        return json.dumps(to_pyperf(data), indent=1, default=results._json_default) + "\n"
    if fmt == "pytest-benchmark":
        return json.dumps(to_pytest_benchmark(data), indent=1, default=results._json_default) + "\n"
    if fmt == "asv":
        return "".join(f"{p}\n" for p in write_asv(data, out_dir))
    if fmt == "csv":
        return data.samples.to_csv(index=False, float_format="%.6g")
    return json.dumps({"path": str(data.path), "metadata": data.metadata, "samples": _records(data.samples),
                       "summary": _records(data.summary), "state": _records(data.state),
                       "tables": {k: _records(v) for k, v in data.tables.items()}},
                      indent=1, default=results._json_default) + "\n"
