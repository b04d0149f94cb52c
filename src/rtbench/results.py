"""A run folder: metadata.json, finished cells, tidy samples.csv and summary.csv.

Layout of results/NAME/:
  metadata.json          schema version, machine, versions, git commit(s), command lines, start/end
  cells/*.json           one file per finished cell (the unit of resume), written atomically, each
                         with the commit of the code that measured it
  cells.npz              or all of them in one file (`rtbench compact`: results.compact_run, the format rtbench.compact)
  samples.csv            one row per timed repeat (rebuilt from cells/)
  summary.csv            one row per cell: median and spread
  <table>.csv            every other table the cells wrote (regression.csv, peers.csv, ...)
  <name>.csv, figures/   what each experiment kind makes of them (rtbench.outputs, rtbench.kinds)
Every file is written to a temporary name and renamed, so a killed run never leaves half a file.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import os
import platform
import shutil
import sys
import tempfile
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import numpy as np
import pandas as pd

from . import compact, schema
from .core.errors import RtbenchError

SCHEMA_VERSION = 1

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


def read_csv(path, **kw) -> pd.DataFrame:
    """A CSV of a run folder: an empty file is an empty table; a file that is not CSV text (binary,
    not UTF-8, unreadable, ragged) is one line naming it, never a pandas traceback."""
    try:
        return pd.read_csv(path, **kw)
    except pd.errors.EmptyDataError:
        return pd.DataFrame()
    except FileNotFoundError:
        raise RtbenchError(f"{path}: no such file") from None
    except OSError as e:
        raise RtbenchError(f"{path}: cannot be read ({e.strerror or e})") from None
    except UnicodeDecodeError:
        raise RtbenchError(f"{path}: not a CSV file (not UTF-8 text)") from None
    except (pd.errors.ParserError, ValueError) as e:
        raise RtbenchError(f"{path}: not a readable CSV file ({str(e).splitlines()[0][:160]})") from None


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
    """Python's, rtbench's own dependencies' and those of every registered backend (what each
    declares it needs, Backend.requires), where installed."""
    from rtbench import tracers

    out = {"python": platform.python_version()}
    need = ["rtbench", "numpy", "pandas", "matplotlib"]
    for name in tracers.names():
        for req in tracers.declared(name, "requires", ()) or ():
            need += [p for p in req.split("|") if p not in need]
    for pkg in need:
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            v = _module_version(pkg)  # a package put on the path without its dist-info
            if v:
                out[pkg] = v
    return out


# distribution -> (module, attribute path) of the version it reports about itself
MODULE_VERSION = {"warp-lang": ("warp", "config.version"), "mitsuba": ("mitsuba", "__version__"),
                  "drjit": ("drjit", "__version__"), "cupy": ("cupy", "__version__"),
                  "embreex": ("embreex", "__version__"), "numba": ("numba", "__version__")}


def _module_version(dist: str) -> str | None:
    """The version a distribution's module reports (MODULE_VERSION), where it is importable;
    None where not (a broken or missing package is no reason to fail the run's metadata)."""
    import importlib
    import importlib.util

    mod, attr = MODULE_VERSION.get(dist, (dist.replace("-", "_"), "__version__"))
    try:
        if importlib.util.find_spec(mod) is None:
            return None
        v = importlib.import_module(mod)
        for part in attr.split("."):
            v = getattr(v, part)
        return str(v)
    except Exception:  # noqa: BLE001  an import that fails here fails its backend later, with its reason
        return None


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text(encoding="utf-8").splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def git_commit() -> dict:
    """{"commit", "dirty", "from", "version"} of the code measuring (rtbench.buildinfo): git's in a
    checkout, the build's when installed, else commit None and "not from a git checkout"."""
    from .buildinfo import code

    return code()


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

@dataclass(frozen=True)
class BadCell:
    """A cell file that does not count as done: ``why`` (one line), and the suffix it is moved
    aside with on resume (.corrupt: not a whole record; .invalid: a record failing the schema)."""

    path: Path
    why: str
    suffix: str


def check_cell(path) -> tuple[dict | None, BadCell | None]:
    """(record, None) for a whole, valid cell file; else (None, BadCell). Whole: readable JSON, an
    object with its cell and its tables' rows (issue 14.7: a truncated file was never re-measured
    and its samples vanished from the tables); valid: rtbench.schema's check (a wrong-typed or
    impossible value once crashed report and every resume, or entered the tables)."""
    path = Path(path)
    try:
        c = json.loads(path.read_bytes().decode("utf-8"))
    except OSError as e:
        return None, BadCell(path, f"cannot be read ({e.strerror or e})", ".corrupt")
    except UnicodeDecodeError:
        return None, BadCell(path, "not UTF-8 text", ".corrupt")
    except (json.JSONDecodeError, RecursionError):
        return None, BadCell(path, "not whole JSON (cut short or empty)", ".corrupt")
    try:
        schema.check_record(c)
    except schema.Invalid as e:
        return None, BadCell(path, str(e), ".corrupt" if isinstance(e, schema.NotWhole) else ".invalid")
    return c, None


def read_cell(path) -> dict | None:
    """A cell file's record, or None where it is not a whole, valid record (check_cell)."""
    return check_cell(path)[0]


_warned: set = set()


def read_cells(run, warn: bool = True) -> tuple[list[tuple[Path, dict]], list[BadCell]]:
    """([(file, record)] of every whole, valid cell, [BadCell of the others]); a compacted run's
    records (RUN/cells.npz, rtbench.compact) come first, as if files, checked alike. With
    ``warn``, the cells left out are one warning line on stderr, once per run folder and process
    (report, compare-runs, export and load_run read the cells several times)."""
    good, bad = [], []
    for f, rec in compact.read(run):
        try:
            schema.check_record(rec)
        except schema.Invalid as e:
            bad.append(BadCell(f, str(e), ".invalid"))
        else:
            good.append((f, rec))
    cells = Path(run) / "cells"
    for f in sorted(cells.glob("*.json")) if cells.is_dir() else []:
        rec, b = check_cell(f)
        (bad.append(b) if rec is None else good.append((f, rec)))
    if bad and warn:
        key = (str(cells.resolve()), tuple(b.path.name for b in bad))
        if key not in _warned:
            _warned.add(key)
            print(f"rtbench: warning: {run}: {skipped_line(bad)}", file=sys.stderr)
    return good, bad


def has_cells(run) -> bool:
    """Whether the run keeps its cells: cells/ or a compacted cells.npz."""
    return (Path(run) / "cells").is_dir() or compact.path(run).is_file()


def skipped_line(bad: list[BadCell]) -> str:
    first = f"{bad[0].path.name}: {bad[0].why}"
    more = f", and {len(bad) - 1} more" if len(bad) > 1 else ""
    return (f"{len(bad)} cell {'file' if len(bad) == 1 else 'files'} left out, not a whole valid record "
            f"({first}{more}); resuming the run measures {'it' if len(bad) == 1 else 'them'} again")


def require_cells(run) -> None:
    """Refuse (one line) a run folder holding no finished cell: report and compare-runs alike."""
    run = Path(run)
    if not has_cells(run) or read_cells(run)[0]:
        return  # a folder of tables only (no cells): its samples.csv is checked where it is read
    raise RtbenchError(f"{run}: no finished cell (none measured yet, or every one failed or was set aside); "
                       "nothing to report or compare")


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
    return dict(sorted(out.items(), key=lambda kv: (-kv[1], kv[0])))  # most cells first


def identity_hash(identity: tuple) -> str:
    return hashlib.sha256(json.dumps(list(identity)).encode()).hexdigest()[:16]


def identity_of(cell: dict) -> tuple | None:
    """Cell.identity of a cell file's "cell" record (a file from before rounds is round 0)."""
    try:
        return (str(cell["experiment"]), str(cell["kind"]), str(cell["backend"]), str(cell["scene"]),
                int(cell["width"]), int(cell["height"]), str(cell.get("block") or ""), int(cell.get("round", 0) or 0))
    except (KeyError, TypeError, ValueError):
        return None


def run_status(run, meta: dict) -> str | None:
    """None for a run that measured every cell it planned; else one line saying how far it got and
    how to resume: "incomplete: 31 of 140 cells (stopped); resume with: rtbench run ..." (issue 14.11)."""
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
    df = read_csv(p, dtype={"block": str})
    if df.empty or "frame_ms" not in df.columns:
        raise RtbenchError(f"{p}: holds no timed frames (empty, or not a samples.csv)")
    if "block" not in df.columns:
        df["block"] = ""
    df["block"] = df["block"].fillna("")
    if "round" not in df.columns:  # a run made before rounds: one round
        df["round"] = 0
    return df


def run_folder(run) -> Path:
    """``run`` as a Path, or a one-line RtbenchError where it is no folder or no run's."""
    run = Path(run)
    if not run.is_dir():
        raise RtbenchError(f"{run}: no such run folder")
    if not (run / "metadata.json").is_file():
        raise RtbenchError(f"{run}: not a run folder (no metadata.json; 'rtbench run ... --out {run}' makes one)")
    return run


def load_run(run) -> dict:
    run = run_folder(run)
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
        if has_cells(self.path):  # from the cells, at full precision
            self.frames = cell_frames(self.path)
            self.samples = tidy_samples(self.frames)
            self.summary = summarize(self.samples)
            if self.samples.empty:
                self.samples = self.summary = pd.DataFrame()
        else:  # a folder of tables only (no cells/): its CSVs stand for the cells' tables
            self.frames = {p.stem: read_csv(p) for p in sorted(self.path.glob("*.csv"))
                           if p.stem not in ("samples", "summary")}
            self.samples = self._read("samples", {"block": str}) if (self.path / "samples.csv").is_file() else pd.DataFrame()
            self.summary = self._read("summary", {"block": str}) if (self.path / "summary.csv").is_file() else pd.DataFrame()
        for df in (self.samples, self.summary):
            if "block" in df.columns:
                df["block"] = df["block"].fillna("")
        self.tables = {**self.frames, "samples": self.samples, "summary": self.summary}

    def _read(self, name, dtype=None):
        try:
            return read_csv(self.path / f"{name}.csv", dtype=dtype, keep_default_na=False, na_values=[""])
        except pd.errors.EmptyDataError:  # a run of table-only experiments (regression, refine)
            return pd.DataFrame()

    def csv(self, name, **kw):
        p = self.path / f"{name}.csv"
        return read_csv(p, **kw) if p.is_file() else None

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


def tidy_samples(frames: dict) -> pd.DataFrame:
    """samples.csv's rows from the cells' tables: every column of SAMPLE_COLUMNS, in cell order."""
    samples = frames.get("samples", pd.DataFrame(columns=SAMPLE_COLUMNS))
    for c in SAMPLE_COLUMNS:
        if c not in samples.columns:
            samples[c] = np.nan
    samples = samples[SAMPLE_COLUMNS + [c for c in samples.columns if c not in SAMPLE_COLUMNS]]
    samples["block"] = samples["block"].fillna("").astype(str)
    samples["round"] = samples["round"].fillna(0).astype(int)
    return samples.sort_values(CELL_KEYS + ["round", "repeat"], kind="stable").reset_index(drop=True)


def write_tables(run) -> dict[str, Path]:
    """samples.csv, summary.csv and every other table the cells wrote (RUN/<name>.csv), from the
    finished cells. The kinds' own tables are made by rtbench.outputs."""
    run = Path(run)
    frames = cell_frames(run)
    samples = tidy_samples(frames)
    written = {"samples": write_csv(run / "samples.csv", samples),
               "summary": write_csv(run / "summary.csv", summarize(samples))}
    for name, df in frames.items():
        if name != "samples" and not df.empty:
            written[name] = write_csv(run / f"{name}.csv", df)
    return written


# ---------------------------------------------------------------- compacting a run (rtbench compact)

def compact_run(run, drop_images: bool = False) -> dict:
    """Packs RUN/cells/*.json (and any cells.npz already there) into RUN/cells.npz, checks that it
    reads back as the same records, then removes cells/ and what is rebuilt from the cells
    (REBUILT), and with ``drop_images`` the measured images (IMAGES). Returns what it did."""
    run = run_folder(run)
    good, bad = read_cells(run)  # already compacted cells included
    if not good:
        raise RtbenchError(f"{run}: no finished cells to compact")
    records = [(f.name, rec) for f, rec in good]
    data = compact.pack(records)
    back = compact.unpack(data)
    if json.dumps(back, sort_keys=True) != json.dumps(records, sort_keys=True):
        raise RtbenchError(f"{run}: the packed cells do not read back the same; nothing removed")
    before = _size(run)
    write_tables(run)  # the summary tables, from the cells, before the cell files go
    atomic_write(compact.path(run), data)
    gone = [run / "cells"] + [run / n for n in compact.REBUILT] + ([run / n for n in compact.IMAGES] if drop_images else [])
    for p in gone:
        if p.is_dir():
            shutil.rmtree(p)
        elif p.exists():
            p.unlink()
    return {"cells": len(records), "not_whole": len(bad), "bytes_before": before, "bytes_after": _size(run),
            "file": compact.path(run)}


def _size(run: Path) -> int:
    return sum(p.stat().st_size for p in run.rglob("*") if p.is_file())


def state_table(run) -> "pd.DataFrame":
    """One row per measured cell of a run folder: its start and end state side by side
    (cells/KEY.json's "state"; cells from before this was recorded have none and are left out)."""
    from . import machine

    rows = []
    for _, rec in read_cells(run)[0]:  # cells/*.json or a compacted cells.npz
        st, c = rec.get("state"), rec.get("cell") or {}
        if not isinstance(st, dict) or not c:
            continue
        row = {k: c.get(k) for k in ("experiment", "backend", "scene", "width", "height", "block")}
        row["round"] = int(c.get("round", 0) or 0)
        for when in ("start", "end"):
            snap = st.get(when) or {}
            cpu, gpu = snap.get("cpu") or {}, snap.get("gpu") or {}
            row[f"cpu_mhz_{when}"] = cpu.get("mhz_mean")
            row[f"gpu_sm_mhz_{when}"] = gpu.get("sm_mhz")
            row[f"gpu_mem_mhz_{when}"] = gpu.get("mem_mhz")
            row[f"gpu_power_w_{when}"] = gpu.get("power_w")
            row[f"gpu_temp_c_{when}"] = gpu.get("temperature_c")
        row["governor"] = ((st.get("start") or {}).get("cpu") or {}).get("governor")
        row["load1_start"] = ((st.get("start") or {}).get("cpu") or {}).get("load1")
        row["gpu_sm_max_mhz"] = (((st.get("start") or {}).get("gpu") or {}).get("sm_max_mhz")
                                 or ((st.get("end") or {}).get("gpu") or {}).get("sm_max_mhz"))
        row["gpu"] = "unavailable: " + str(((st.get("start") or {}).get("gpu") or {}).get("unavailable")) \
            if "unavailable" in ((st.get("start") or {}).get("gpu") or {}) else "nvml"
        row["throttled"] = ",".join(machine.throttled(st))
        rows.append(row)
    return pd.DataFrame(rows)
