"""A run folder: metadata.json, finished cells, tidy samples.csv, summaries and thesis-shaped tables.

Layout of results/NAME/:
  metadata.json          schema version, machine, versions, git commit, command lines, start/end
  cells/*.json           one file per finished cell (the unit of resume), written atomically
  samples.csv            one row per timed repeat (rebuilt from cells/)
  summary.csv            one row per cell: median and spread
  table_a1_<b>.csv ...   thesis-shaped pivots beside the thesis's figures and the speed-up
  regression.csv         embree-regression: agreement figures and speed ratios
Every file is written to a temporary name and renamed, so a killed run never leaves half a file.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import platform
import subprocess
import tempfile
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import numpy as np
import pandas as pd

from .core.errors import RtbenchError

SCHEMA_VERSION = 1
THESIS_DIR_ENV = "RTBENCH_THESIS"
# The thesis's GPU and its peak (chapter 6), for labels.
THESIS_GPU = "GTX 1060 6 GB"
USABLE_FPS = 10.0  # Table 5.1: the interactive camera needs about 10 FPS

_UMASK = os.umask(0)
os.umask(_UMASK)

CELL_KEYS = ["experiment", "backend", "scene", "width", "height", "block"]
SAMPLE_COLUMNS = [
    "experiment", "backend", "kind", "scene", "triangles", "width", "height", "block", "round", "repeat",
    "frame_ms", "gpu_ms", "build_ms", "upload_ms", "download_ms", "end_to_end_ms", "rays",
    "nodes_visited", "tris_tested", "hits", "shadow_rays", "rays_per_s", "fps", "bvh_bytes", "sah_cost",
]
SUMMARY_COLUMNS = CELL_KEYS + [
    "triangles", "n", "rounds", "round_spread_pct", "frame_ms_median", "frame_ms_q1", "frame_ms_q3", "frame_ms_min", "frame_ms_max",
    "spread_pct", "fps", "rays_per_s", "rays_median", "end_to_end_ms_median", "build_ms",
    "nodes_visited_median", "tris_tested_median", "hits_median", "bvh_bytes", "sah_cost",
]


# ---------------------------------------------------------------- atomic files

def atomic_write(path, data: str | bytes) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; results are for everyone to read
        with os.fdopen(fd, "wb") as f:
            f.write(data.encode() if isinstance(data, str) else data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def write_json(path, obj) -> Path:
    return atomic_write(path, json.dumps(obj, indent=2, default=_json_default) + "\n")


def write_csv(path, df: pd.DataFrame, index: bool = False) -> Path:
    return atomic_write(path, df.to_csv(index=index, float_format="%.6g"))


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def read_json(path) -> dict:
    try:
        return json.loads(Path(path).read_bytes().decode("utf-8"))
    except FileNotFoundError:
        raise RtbenchError(f"{path}: no such file") from None
    except OSError as e:
        raise RtbenchError(f"{path}: cannot be read ({e.strerror})") from None
    except UnicodeDecodeError as e:
        raise RtbenchError(f"{path}: not UTF-8 text (byte 0x{e.object[e.start]:02x} at offset {e.start})") from None
    except (json.JSONDecodeError, RecursionError) as e:
        raise RtbenchError(f"{path}: not valid JSON ({str(e)[:200]})") from None


def read_metadata(path) -> dict:
    """A run's metadata.json: a JSON object (``[]`` or ``null`` is one line, not a traceback
    further on); a list it must hold ("invocations", "notes", "failures") defaults to empty."""
    meta = read_json(path)
    if not isinstance(meta, dict):
        raise RtbenchError(f"{path}: not a run's metadata (a JSON object expected, got {type(meta).__name__})")
    for key in ("invocations", "notes", "failures"):
        if not isinstance(meta.get(key, []), list):
            raise RtbenchError(f"{path}: '{key}' is not a list")
        meta.setdefault(key, [])
    for key in ("git", "machine"):
        if meta.get(key) is not None and not isinstance(meta[key], dict):
            raise RtbenchError(f"{path}: '{key}' is not an object")
    return meta


# ---------------------------------------------------------------- metadata

def _versions() -> dict:
    out = {"python": platform.python_version()}
    for pkg in ("rtbench", "numpy", "numba", "embreex", "cupy-cuda12x", "cupy-cuda13x", "cupy",
                "pandas", "matplotlib", "warp-lang"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            pass
    return out


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text(encoding="utf-8").splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def git_commit() -> dict:
    # Named by the caller first: the device machine's copy of the tree carries a stale .git whose
    # HEAD is not the commit that was sent (it reported an older commit, "dirty").
    if os.environ.get("RTBENCH_COMMIT"):
        return {"commit": os.environ["RTBENCH_COMMIT"], "dirty": None, "from": "RTBENCH_COMMIT"}
    root = Path(__file__).resolve().parents[1]
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, timeout=10)
        if head.returncode == 0:
            return {"commit": head.stdout.strip(), "dirty": bool(dirty.stdout.strip())}
    except (OSError, subprocess.SubprocessError):
        pass
    return {"commit": None, "dirty": None}  # no git here, and no commit named


def gpu_info() -> dict | None:
    """Device facts of GPU 0 when cupy and a GPU are there, else None."""
    try:
        from rtbench.tracers import cuda

        if cuda.unavailable() is None:
            return cuda.device_info()
    except Exception:  # no cupy, no driver: a CPU machine
        pass
    return None


def machine_metadata() -> dict:
    from . import machine

    gpu = gpu_info()
    return {
        "hostname": platform.node(),
        "os": platform.platform(),
        "cpu": _cpu_model(),
        "cores": os.cpu_count(),
        "gpu": gpu,
        "host": machine.static(),  # CPU model, ISA flags, cores, RAM (rtbench.machine)
        "label": (f"GPU: {gpu['gpu']} (CPU: {_cpu_model()}, {os.cpu_count()} cores)" if gpu
                  else f"CPU only ({_cpu_model()}, {os.cpu_count()} cores), no GPU"),
    }


def now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def new_metadata(argv, experiments, backends, skipped, quick, repeats) -> dict:
    return {
        "schema_version": SCHEMA_VERSION,
        "start": now(),
        "end": None,
        "command": " ".join(argv),
        "invocations": [],
        "experiments": experiments,
        "backends": backends,
        "skipped_backends": skipped,
        "quick": quick,
        "repeats_override": repeats,
        "machine": machine_metadata(),
        "versions": _versions(),
        "git": git_commit(),
        "notes": [],
        "failures": [],
    }


# ---------------------------------------------------------------- loading a run

def read_cell(path) -> dict | None:
    """A cell file's record, or None where it is not a whole record: unreadable, not JSON (a
    truncated or empty file), not an object, or without its cell and its tables' rows. Only a
    whole record counts as done (issue 14.7: a truncated file was never re-measured and its
    samples vanished from the tables)."""
    try:
        c = json.loads(Path(path).read_bytes().decode("utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError):
        return None
    if not isinstance(c, dict) or not isinstance(c.get("cell"), dict):
        return None
    tables = c.get("tables")
    if not isinstance(tables, dict) or not tables:
        return None
    for rows in tables.values():
        if not isinstance(rows, list) or not rows or not all(isinstance(r, dict) for r in rows):
            return None
    return c


def read_cells(run) -> tuple[list[tuple[Path, dict]], list[Path]]:
    """([(file, record)] of every whole cell file, [files that are not whole records])."""
    good, bad = [], []
    cells = Path(run) / "cells"
    for f in sorted(cells.glob("*.json")) if cells.is_dir() else []:
        rec = read_cell(f)
        (bad.append(f) if rec is None else good.append((f, rec)))
    return good, bad


def cell_frames(run) -> dict[str, pd.DataFrame]:
    """Every table the cells wrote ("samples", "regression", ...) as one DataFrame each; every row
    carries its cell's ``round`` (0 for runs made before rounds). A file that is not a whole
    record is left out here (the runner measures its cell again)."""
    tables: dict[str, list] = {}
    for _, c in read_cells(run)[0]:
        rnd = int(c["cell"].get("round", 0) or 0)
        for name, rows in c["tables"].items():
            tables.setdefault(name, []).extend({**r, "round": r.get("round", rnd)} for r in rows)
    return {k: pd.DataFrame(v) for k, v in tables.items()}


def cell_commits(run, meta: dict | None = None) -> dict[str, int]:
    """How many of the run's cells each commit measured (cells/*.json's "git"; a cell from before
    per-cell commits counts under the folder's first commit, metadata's "git")."""
    meta = meta if meta is not None else (read_metadata(Path(run) / "metadata.json")
                                          if (Path(run) / "metadata.json").is_file() else {})
    folder = (meta.get("git") or {}).get("commit")
    out: dict[str, int] = {}
    for _, c in read_cells(run)[0]:
        git = c.get("git")
        commit = str((git.get("commit") if isinstance(git, dict) else None) or folder)
        out[commit] = out.get(commit, 0) + 1
    return out


def run_status(run, meta: dict) -> str | None:
    """None for a run that measured every cell it planned; else one line saying how far it got and
    how to resume: "incomplete: 31 of 140 cells (stopped); resume with: rtbench run ..." (issue 14.11)."""
    from .cells import identity_hash, identity_of

    planned = meta.get("planned")
    command = meta.get("resume") or next((i.get("command") for i in reversed(meta.get("invocations") or [])
                                          if isinstance(i, dict) and i.get("command")), None) or meta.get("command")
    resume = f"resume with the same command: {command}" if command else "resume with the command that made it"
    if not isinstance(planned, list):  # a folder from before planned cells were recorded
        return None if meta.get("end") else f"incomplete: the run never finished; {resume}"
    have = set()
    for _, rec in read_cells(run)[0]:
        i = identity_of(rec["cell"])
        if i is not None:
            have.add(identity_hash(i))
    done = sum(h in have for h in planned)
    if done == len(planned) and meta.get("end"):
        return None
    if meta.get("status") == "stopped":
        how = "stopped"
    elif not meta.get("end"):
        how = "killed, or still running"
    else:
        how = f"{len(meta.get('failures') or [])} failed"
    return f"incomplete: {done} of {len(planned)} cells ({how}); {resume}"


def note_commits(run, meta: dict) -> None:
    """metadata's "commits" (cells per commit) and, when a resumed run mixed commits, a note."""
    commits = cell_commits(run, meta)
    meta["commits"] = commits
    meta["notes"] = [n for n in meta.get("notes", []) if not n.startswith(MIXED_COMMITS)]
    if len(commits) > 1:
        meta["notes"].append(mixed_commits_note(commits))


MIXED_COMMITS = "cells measured under different commits"


def mixed_commits_note(commits: dict[str, int]) -> str:
    return (f"{MIXED_COMMITS} (a run resumed under other code): "
            + ", ".join(f"{c[:10]} ({n} cells)" for c, n in commits.items()))


def load_samples(run) -> pd.DataFrame:
    p = Path(run) / "samples.csv"
    if not p.is_file():
        raise RtbenchError(f"{run}: no samples.csv (is it a run folder? 'rtbench run ... --out {run}')")
    df = pd.read_csv(p, dtype={"block": str})
    df["block"] = df["block"].fillna("")
    if "round" not in df.columns:  # a run made before rounds: one round
        df["round"] = 0
    return df


def load_run(run) -> dict:
    run = Path(run)
    if not run.is_dir():
        raise RtbenchError(f"{run}: no such run folder")
    meta = read_metadata(run / "metadata.json")
    if meta.get("schema_version") != SCHEMA_VERSION:
        raise RtbenchError(f"{run}: results schema {meta.get('schema_version')}, this rtbench reads {SCHEMA_VERSION}")
    return meta


class Run:
    """A run folder as the kinds see it (rtbench.kinds.base): ``path``, ``meta`` (metadata.json),
    ``frames`` (every table its cells wrote, rtbench.results.cell_frames, or the CSVs where a
    folder has no cells/), ``samples`` and ``summary`` (samples.csv, summary.csv), ``tables``
    (all of these by name) and ``csv(name)`` (RUN/name.csv, or None)."""

    def __init__(self, path):
        self.path = Path(path)
        self.meta = read_metadata(self.path / "metadata.json") if (self.path / "metadata.json").is_file() else {}
        self.frames = cell_frames(self.path)
        self.samples = self._read("samples", {"block": str}) if (self.path / "samples.csv").is_file() else pd.DataFrame()
        self.summary = self._read("summary", {"block": str}) if (self.path / "summary.csv").is_file() else pd.DataFrame()
        for df in (self.samples, self.summary):
            if "block" in df.columns:
                df["block"] = df["block"].fillna("")
        self.tables = {**self.frames, "samples": self.samples, "summary": self.summary}

    def _read(self, name, dtype=None):
        try:
            return pd.read_csv(self.path / f"{name}.csv", dtype=dtype, keep_default_na=False, na_values=[""])
        except pd.errors.EmptyDataError:  # a run of table-only experiments (regression, refine)
            return pd.DataFrame()

    def csv(self, name, **kw):
        p = self.path / f"{name}.csv"
        return pd.read_csv(p, **kw) if p.is_file() else None

    @property
    def backends(self) -> list[str]:
        return list(self.meta.get("backends", []))


# ---------------------------------------------------------------- summaries and tables

def summarize(samples: pd.DataFrame) -> pd.DataFrame:
    """Median and spread of each cell (IQR, min, max) over its repeats, all rounds pooled; with
    rounds, ``round_spread_pct`` is the range of the rounds' medians over the median."""
    if samples.empty:
        return pd.DataFrame(columns=SUMMARY_COLUMNS)
    if "round" not in samples.columns:
        samples = samples.assign(round=0)
    g = samples.groupby(CELL_KEYS + ["triangles"], sort=False, dropna=False)
    ms = g["frame_ms"]
    per_round = samples.groupby(CELL_KEYS + ["triangles", "round"], sort=False, dropna=False)["frame_ms"].median()
    rg = per_round.groupby(level=list(range(len(CELL_KEYS) + 1)), sort=False, dropna=False)
    out = pd.DataFrame({
        "n": ms.count(),
        "rounds": g["round"].nunique(),
        "round_spread_pct": 100 * (rg.max() - rg.min()) / ms.median(),
        "frame_ms_median": ms.median(),
        "frame_ms_q1": ms.quantile(0.25),
        "frame_ms_q3": ms.quantile(0.75),
        "frame_ms_min": ms.min(),
        "frame_ms_max": ms.max(),
        "end_to_end_ms_median": g["end_to_end_ms"].median(),
        "rays_median": g["rays"].median(),
        "build_ms": g["build_ms"].first(),
        "bvh_bytes": g["bvh_bytes"].first() if "bvh_bytes" in samples.columns else np.nan,
        "sah_cost": g["sah_cost"].first() if "sah_cost" in samples.columns else np.nan,
        "nodes_visited_median": g["nodes_visited"].median(),
        "tris_tested_median": g["tris_tested"].median(),
        "hits_median": g["hits"].median(),
    }).reset_index()
    out["fps"] = 1e3 / out["frame_ms_median"]
    out["rays_per_s"] = out["rays_median"] / (out["frame_ms_median"] / 1e3)
    out["spread_pct"] = 100 * (out["frame_ms_q3"] - out["frame_ms_q1"]) / out["frame_ms_median"]
    return out[SUMMARY_COLUMNS]


def thesis_dir() -> Path | None:
    """The thesis's CSVs: $RTBENCH_THESIS, else the copy shipped in harness/thesis_data."""
    env = os.environ.get(THESIS_DIR_ENV)
    for d in ([Path(env)] if env else []) + [Path(__file__).parent / "thesis_data"]:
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
    s = summary[(summary.experiment == "a1-planes") & (summary.backend == backend)].copy()
    s["resolution"] = _res(s)
    p = s.pivot_table(index="triangles", columns="resolution", values="fps", aggfunc="median", sort=False)
    p = p[sorted(p.columns, key=_pixels)].sort_index()
    return _beside(p, thesis)


def table_a2(summary: pd.DataFrame, backend: str, thesis=None) -> pd.DataFrame:
    s = summary[(summary.experiment == "a2-objects") & (summary.backend == backend)].copy()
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
    s = summary[summary.experiment == "block-size"]
    if s.empty:
        return pd.DataFrame()
    out = s[["backend", "block", "frame_ms_median", "frame_ms_q1", "frame_ms_q3", "fps"]].copy()
    best = out.groupby("backend")["frame_ms_median"].transform("min")
    out["vs_best"] = out["frame_ms_median"] / best
    return out.sort_values(["backend", "frame_ms_median"]).reset_index(drop=True)


def _pixels(res: str) -> int:
    w, h = res.split("x")
    return int(w) * int(h)


def write_tables(run) -> dict[str, Path]:
    """samples.csv, summary.csv and every thesis-shaped table from the finished cells."""
    run = Path(run)
    frames = cell_frames(run)
    written = {}
    samples = frames.get("samples", pd.DataFrame(columns=SAMPLE_COLUMNS))
    for c in SAMPLE_COLUMNS:
        if c not in samples.columns:
            samples[c] = np.nan
    samples = samples[SAMPLE_COLUMNS + [c for c in samples.columns if c not in SAMPLE_COLUMNS]]
    samples["block"] = samples["block"].fillna("").astype(str)
    samples["round"] = samples["round"].fillna(0).astype(int)
    samples = samples.sort_values(CELL_KEYS + ["round", "repeat"], kind="stable").reset_index(drop=True)
    written["samples"] = write_csv(run / "samples.csv", samples)
    summary = summarize(samples)
    written["summary"] = write_csv(run / "summary.csv", summary)
    th = thesis_tables()
    for b in sorted(samples.backend.unique()) if len(samples) else []:
        if ((summary.experiment == "a1-planes") & (summary.backend == b)).any():
            written[f"table_a1_{b}"] = write_csv(run / f"table_a1_{b}.csv", table_a1(summary, b, th.get("a1")), index=True)
        if ((summary.experiment == "a2-objects") & (summary.backend == b)).any():
            written[f"table_a2_{b}"] = write_csv(run / f"table_a2_{b}.csv", table_a2(summary, b, th.get("a2")), index=True)
            written[f"table_5_1_{b}"] = write_csv(run / f"table_5_1_{b}.csv", table_5_1(summary, b, th.get("5.1")), index=True)
    for exp, name in (("a1-planes", "table_rays_a1"), ("a2-objects", "table_rays_a2")):
        t = table_rays(summary, exp)
        if not t.empty:
            written[name] = write_csv(run / f"{name}.csv", t)
    bs = table_block_size(summary)
    if not bs.empty:
        written["table_block_size"] = write_csv(run / "table_block_size.csv", bs)
    for name, df in frames.items():
        if name != "samples" and not df.empty:
            written[name] = write_csv(run / f"{name}.csv", df)
    if "flop-budget" in set(samples.experiment):
        from . import flops

        meta = read_json(run / "metadata.json") if (run / "metadata.json").is_file() else {}
        fb = flops.budget(summary, (meta.get("machine") or {}).get("gpu"),
                          gpu_backends=set(samples.backend[samples.kind == "gpu"]))
        if not fb.empty:
            written["flop_budget"] = write_csv(run / "flop_budget.csv", fb)
    return written

