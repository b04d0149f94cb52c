"""The one runner: experiments (data, experiments/*.toml) expanded into cells, each cell measured
by its experiment's kind (rtbench.kinds), finished cells kept for resume. It only measures: the
tables and figures are made afterwards from the cells (rtbench.outputs, by `rtbench run`).

A cell is one (experiment, backend, scene, resolution, block) combination. Cells are run grouped
by scene so that each scene is loaded and its BVH built once, prepared once per backend and freed
before the next. A finished cell is one atomically written file under cells/; re-running into the
same folder skips those, so a run killed at any moment resumes where it stopped.

Adding an experiment: a .toml file; a new way of measuring: a kind (docs/extending.md).
The cell loop's body is rtbench.cells.CellRunner, the same here and on a Dask worker.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shlex
import signal
import sys
import threading
import time
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path

from rtbench import experiments as exps
from . import kinds, results
from .cells import Cell, CellRunner, Context, code_commit, write_record  # noqa: F401  Context: for callers
from .core import limits
from .core.errors import AgreementError, RtbenchError
from .core.limits import comma_list
from .results import identity_hash, identity_of

# ---------------------------------------------------------------- expanding experiments

def _parse_res(s: str) -> tuple[int, int]:
    m = re.fullmatch(r"(\d+)x(\d+)", str(s))
    if not m:
        raise RtbenchError(f"resolution '{s}' is not WxH")
    return int(m.group(1)), int(m.group(2))


def _scenes(spec: dict, models_dir, notes: list | None = None) -> list[str]:
    from .core.scenes.models import available_models, search_dirs

    out = []
    for s in spec.get("scenes", []):
        if s == "models:*":  # every model found, those named elsewhere in the list excepted
            found = available_models(models_dir)
            if not found and notes is not None:  # once silent: 0 cells and exit 0
                notes.append(f"{spec['name']}: scenes 'models:*': no model found in "
                             f"{', '.join(str(d) for d in search_dirs(models_dir))} (rtbench fetch-models, or --models DIR)")
            out += [m for m in found if m not in spec["scenes"]]
        else:
            out.append(s)
    return out


def plan(names, backends, quick=False, repeats=None, models_dir=None, rounds=1):
    """(cells, notes): every cell of the experiments for the usable backends, and why some are not run.
    ``rounds`` K > 1: every timed cell K times, round-major (all cells, then all again), so that
    between-round variance (drift, another process, a throttled spell) is measured, not only the
    back-to-back frames of one cell."""
    cells, notes = [], []
    for spec in exps.expand(names, quick):
        kind = spec.get("kind")
        try:
            k = kinds.get(kind)
        except RtbenchError as e:
            raise RtbenchError(f"experiment '{spec['name']}': {e}") from None
        allowed = spec.get("backends")
        bs, why = k.plan_backends(spec, backends)
        if why:
            notes.append(f"{spec['name']}: {why}")
            continue
        if not bs:
            notes.append(f"{spec['name']}: skipped, needs {' or '.join(allowed or ['another backend'])} "
                         f"(available here: {', '.join(backends) or 'none'})")
            continue
        opts = tuple((o, tuple(spec[o])) for o in k.options if o in spec)
        res = [_parse_res(r) for r in spec.get("resolutions", [])]
        renders = {_parse_res(r) for r in spec.get("renders", [])}
        blocks = spec.get("blocks", [""])
        for blk in blocks:
            if blk and not re.fullmatch(r"\d+x\d+", blk):
                raise RtbenchError(f"experiment '{spec['name']}': block '{blk}' is not BXxBY")
        for scene in _scenes(spec, models_dir, notes):
            for w, h in res:
                for b in bs:
                    for blk in blocks:
                        cells.append(Cell(spec["name"], kind, b, scene, w, h, blk,
                                          int(repeats or spec.get("repeats", 5)), int(spec.get("warmup", 1)),
                                          (w, h) in renders, options=opts))
    cells = [replace(c, round=r) for r in range(rounds) for c in cells
             if r == 0 or not kinds.get(c.kind).once]  # a check or a profile: the first round only
    return cells, notes


def prepare_run(names, backends, quick=False, repeats=None, models_dir=None, builder="binned", rounds=1):
    """What a run (or its --dry-run) checks before anything is measured: the builder, the backends,
    every experiment's cells. Returns (usable, skipped, cells, notes)."""
    from .core.bvh import BUILDERS

    if builder not in BUILDERS:
        raise RtbenchError(f"unknown BVH builder '{builder}'; valid: {', '.join(BUILDERS)}")
    usable, skipped = resolve_backends(backends)
    if not usable:
        raise RtbenchError("no backend can run here: " + "; ".join(f"{n}: {w}" for n, w in skipped.items())
                           if skipped else "no backend named (--backends is empty)")
    rounds = limits.check("rounds", rounds, "--")
    if repeats is not None:
        repeats = limits.check("repeats", repeats, "--")
    cells, notes = plan(names, usable, quick, repeats, models_dir, int(rounds))
    return usable, skipped, cells, notes


def resolve_backends(requested: str | None):
    """(usable, skipped {name: why}); default: every backend available here."""
    from rtbench import tracers
    if requested is None:
        names = tracers.names()
    else:  # "" is no backend (it once meant all); "numba,numba" an error (it once measured each cell twice)
        names = comma_list(requested, "--backends",
                           none=f"no backend named in --backends (got '{requested}'); valid: {', '.join(tracers.names())}, "
                                "or leave --backends out for every backend available here")
    usable, skipped = [], {}
    for n in names:
        if n not in tracers.names():
            raise RtbenchError(f"unknown backend '{n}'; valid: {', '.join(tracers.names())}")
        why = tracers.availability(n)
        if why is None:
            usable.append(n)
        else:
            skipped[n] = why
    return usable, skipped


# ---------------------------------------------------------------- lock, progress

class RunLock:
    """A lock on OUT/.lock: a second run into the same folder refuses at once. An OS lock (flock on
    POSIX, msvcrt's byte lock on Windows): the system drops it when the process dies, so a killed
    run never leaves the folder locked."""

    def __init__(self, out: Path):
        self.path = out / ".lock"
        self.f = None

    def __enter__(self):
        self.f = open(self.path, "a+", encoding="utf-8")
        try:
            _lock_file(self.f)
        except OSError:  # held by another process (BlockingIOError on POSIX, PermissionError on Windows)
            try:
                self.f.seek(0)
                who = self.f.read().strip() or "another process"
            except OSError:  # Windows: the locked byte cannot be read
                who = "another process"
            self.f.close()
            raise RtbenchError(f"{self.path.parent}: another rtbench run ({who}) is writing into this folder; "
                               "wait for it or choose another --out") from None
        self.f.seek(0)
        self.f.truncate()
        self.f.write(f"pid {os.getpid()}")
        self.f.flush()
        return self

    def __exit__(self, *a):
        _unlock_file(self.f)
        self.f.close()


def _lock_file(f) -> None:
    """Lock ``f`` without waiting; OSError when another process holds it."""
    try:
        import fcntl
    except ImportError:  # Windows
        import msvcrt

        f.seek(0)
        msvcrt.locking(f.fileno(), msvcrt.LK_NBLCK, 1)  # the first byte: enough for one lock
        return
    fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)


def _unlock_file(f) -> None:
    try:
        import fcntl
    except ImportError:
        import msvcrt

        f.seek(0)
        try:
            msvcrt.locking(f.fileno(), msvcrt.LK_UNLCK, 1)
        except OSError:
            pass
        return
    fcntl.flock(f, fcntl.LOCK_UN)


def _hms(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


class Progress:
    """[done/total] bar, current cell, elapsed and time left (weighted by each cell's pixels x frames)."""

    def __init__(self, cells, stream=None, width=24):
        self.total = len(cells)
        self.cost_total = sum(c.cost for c in cells) or 1
        self.done = 0
        self.cost_done = 0.0
        self.t0 = time.perf_counter()
        self.stream = stream or sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.width = width
        self.current = ""
        from .core import compiling

        self.compiled0 = compiling.seconds()

    def line(self, current: str) -> str:
        from .core import compiling

        el = time.perf_counter() - self.t0
        comp = min(compiling.seconds() - self.compiled0, el)  # one-time: no measure of the cells to come
        work = el - comp
        frac = self.cost_done / self.cost_total
        left = "?" if self.cost_done == 0 or work <= 0 else _hms(work / frac - work)
        n = int(self.width * self.done / max(self.total, 1))
        spent = f" ({_hms(comp)} of it compiling)" if comp >= 1 else ""
        return (f"[{'#' * n}{'.' * (self.width - n)}] {self.done}/{self.total} cells, "
                f"{_hms(el)} elapsed{spent}, ~{left} left | {current}")

    def show(self, current: str):
        self.current = current
        s = self.line(current)
        if self.tty:
            self.stream.write("\r\033[K" + s)
        else:
            self.stream.write(s + "\n")
        self.stream.flush()

    def step(self, cell: Cell):
        self.done += 1
        self.cost_done += cell.cost

    def compiling(self, msg: str):
        """A one-time compile began inside the current cell: the line says so while it runs."""
        s = f"{self.line(self.current)} | {msg}"
        self.stream.write(("\r\033[K" + s) if self.tty else s + "\n")
        self.stream.flush()

    def close(self):
        if self.tty:
            self.stream.write("\n")
        self.stream.flush()


# ---------------------------------------------------------------- the run

def _load():
    """1-minute load average (other work on the machine skews CPU timings: the report says so)."""
    try:
        return round(os.getloadavg()[0], 2)
    except OSError:
        return None


def _run_here(todo, out, prog, meta, models_dir, builder) -> list[dict]:
    """The cells in this process, one CellRunner for the run; returns the failures."""
    from .core import compiling

    compiling.watch("run")
    compiling.notify = prog.compiling
    cr = CellRunner(models_dir, builder)
    failures = []
    try:
        for c in todo:
            prog.show(c.label)
            rec = cr.measure(c, out)
            if "error" in rec:
                failures.append({"cell": c.label, "error": rec["error"]})
            else:
                write_record(out, c, rec)
            meta.setdefault("backend_info", {}).update(cr.backend_info)
            prog.step(c)
    finally:
        compiling.notify = None
        cr.close()
    return failures


def run(names, out, backends=None, quick=False, repeats=None, models_dir=None, argv=None,
        stream=None, builder="binned", scheduler=None, workers=None, rounds=1) -> dict:
    """Run the experiments into ``out``; returns {"cells", "ran", "kept", "failures", "check_failures", "notes"}
    (check_failures: what each kind's ``failed`` found, e.g. backends below the Embree thresholds).
    ``scheduler``: run the cells as Dask tasks instead ("local" or a scheduler's address;
    rtbench.distributed), written here as they finish, resumable the same way."""
    from rtbench import tracers
    out = Path(out)
    usable, skipped, cells, notes = prepare_run(names, backends, quick, repeats, models_dir, builder, rounds)
    if not cells:  # every experiment skipped: say why, and write no folder
        raise RtbenchError("nothing to measure: " + ("; ".join(notes) or "the experiments have no cells"))
    if out.exists() and not out.is_dir():
        raise RtbenchError(f"{out}: exists and is not a folder")
    try:
        (out / "cells").mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise RtbenchError(f"{out}: cannot create the results folder ({e.strerror})") from None
    stream = stream or sys.stderr
    with RunLock(out):
        meta_path = out / "metadata.json"
        argv = list(argv if argv is not None else sys.argv)
        defs = experiment_defs(names, quick)
        if meta_path.is_file():
            meta = results.read_metadata(meta_path)
            if meta.get("schema_version") != results.SCHEMA_VERSION:
                raise RtbenchError(f"{out}: holds results of schema {meta.get('schema_version')}; choose another --out")
            # Resuming with other settings would mix cells of different meaning in one table.
            was = (bool(meta.get("quick")), meta.get("repeats_override"))
            if was != (bool(quick), repeats):
                def say(q, r):
                    return ("--quick" if q else "no --quick") + (f", --repeats {r}" if r else "")
                raise RtbenchError(f"{out} was run with {say(*was)}; resume it with the same, "
                                   f"or choose another --out for {say(bool(quick), repeats)}")
            _check_same_conditions(out, meta, builder, defs)
            _check_same_machine(out, meta)
        else:
            meta = results.new_metadata(argv, list(names), usable, skipped, quick, repeats)
        meta["invocations"].append({"command": " ".join(argv), "start": results.now(), "load_start": _load(),
                                    "git": code_commit()})
        meta["builder"] = builder
        meta["experiment_defs"] = {**(meta.get("experiment_defs") or {}), **defs}
        # what this invocation set out to measure: a stopped run says how much of it is done
        meta["planned"] = [identity_hash(c.identity) for c in cells]
        meta["cells_planned"], meta["cells_done"], meta["status"] = len(cells), None, "running"
        # resuming with more rounds adds rounds; the cells of every round done stay in the tables
        meta["rounds"] = max(int(meta.get("rounds", 1)), int(rounds))
        meta["notes"] = sorted(set(meta.get("notes", [])) | set(notes))
        meta["failures"] = []
        meta["end"] = None
        meta["backends"] = sorted(set(meta.get("backends", [])) | set(usable), key=tracers.names().index)
        # a backend one invocation lacked and a later one ran is not skipped
        meta["skipped_backends"] = {n: w for n, w in {**meta.get("skipped_backends", {}), **skipped}.items()
                                    if n not in meta["backends"]}
        results.write_json(meta_path, meta)
        for n, why in skipped.items():
            stream.write(f"skipped backend {n}: {why}\n")
        for n in notes:
            stream.write(f"note: {n}\n")

        done = _done_cells(out, stream)
        todo = [c for c in cells if c.identity not in done]
        kept = len(cells) - len(todo)
        if kept:
            stream.write(f"resuming {out}: {kept} of {len(cells)} cells already done\n")
        # a round's scenes before the next round's; a scene's cells together, by backend
        first = {}
        for c in todo:
            first.setdefault((c.round, c.scene), len(first))
        todo.sort(key=lambda c: (first[(c.round, c.scene)], usable.index(c.backend)))
        prog = Progress(todo, stream)
        failures = []
        stopped = None
        try:
            if scheduler:
                from . import distributed

                failures, info = distributed.run_runner_cells(todo, out, prog, models_dir=models_dir, builder=builder,
                                                              scheduler=scheduler, workers=workers)
                meta["dask"] = info
                meta.setdefault("backend_info", {}).update(info.get("backend_info", {}))
            else:
                with _sigterm_as_interrupt():
                    failures = _run_here(todo, out, prog, meta, models_dir, builder)
            prog.show("done measuring")
        except KeyboardInterrupt as e:  # Ctrl-C or SIGTERM: the metadata says how far it got
            stopped = e
        finally:
            prog.close()
            have = _done_cells(out, None)
            meta["cells_done"] = sum(c.identity in have for c in cells)
            meta["status"] = "complete" if meta["cells_done"] == len(cells) else "incomplete"
            if stopped is not None:
                meta["status"] = "stopped"
            meta["resume"] = shlex.join(argv)
            meta["failures"] = failures
            meta["end"] = results.now()
            meta["invocations"][-1]["end"] = meta["end"]
            meta["invocations"][-1]["load_end"] = _load()
            results.note_commits(out, meta)
            results.write_json(meta_path, meta)
        if stopped is not None:
            raise RunStopped(f"stopped: incomplete, {meta['cells_done']} of {len(cells)} cells done; "
                             f"resume with the same command: {shlex.join(argv)}") from None
        frames = results.cell_frames(out)
        bad = [line for k in kinds.every() for line in k.failed(frames)]
    return {"cells": len(cells), "ran": len(todo) - len(failures), "kept": kept, "failures": failures,
            "check_failures": bad, "regression_failures": bad, "notes": notes, "skipped": skipped}


class RunStopped(RtbenchError, KeyboardInterrupt):
    """A run stopped by Ctrl-C or SIGTERM, its metadata written: one line saying how far it got and
    how to resume (still a KeyboardInterrupt for callers that stop on one)."""

    exit_code = 130


@contextmanager
def _sigterm_as_interrupt():
    """SIGTERM (a scheduler's kill, `timeout`) unwinds like Ctrl-C, so the metadata is written."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def stop(signum, frame):
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, stop)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def experiment_defs(names, quick) -> dict:
    """{experiment: {"source", "sha256"}}: where each experiment's definition came from and a digest
    of what it says (after --quick), to tell on resume whether it is still the same experiment."""
    out = {}
    for spec in exps.expand(names, quick):
        body = {k: v for k, v in spec.items() if k not in ("name", "source")}
        digest = hashlib.sha256(json.dumps(body, sort_keys=True, default=str).encode()).hexdigest()
        out[spec["name"]] = {"source": spec.get("source", spec["name"]), "sha256": digest}
    return out


def _check_same_conditions(out: Path, meta: dict, builder: str, defs: dict) -> None:
    """Resume measures under the folder's conditions or not at all (issue 14.8): another BVH
    builder, an edited experiment file or another file of the same experiment name would mix
    cells of different meaning in one table."""
    was = meta.get("builder")
    if was is not None and was != builder:
        raise RtbenchError(f"{out} was run with --builder {was}; resume it with the same, "
                           f"or choose another --out for --builder {builder}")
    for name, d in defs.items():
        old = (meta.get("experiment_defs") or {}).get(name)
        if isinstance(old, dict) and old.get("sha256") != d["sha256"]:
            where = (f"from {old.get('source')}, now from {d['source']}" if old.get("source") != d["source"]
                     else f"{d['source']} was edited since")
            raise RtbenchError(f"{out}: experiment '{name}' is not the one this folder measured ({where}); "
                               "resume with the same definition, or choose another --out")


def machine_identity(m: dict) -> tuple:
    """What must not change under a run's timings: the GPU's model, the CPU's model and cores."""
    return ((m.get("gpu") or {}).get("gpu"), m.get("cpu"), m.get("cores"))


def _check_same_machine(out: Path, meta: dict) -> None:
    """Resume on the machine the folder was measured on or not at all: a card or CPU of another
    kind would put two machines' timings in one table (the device lends H100s and H200s alike)."""
    was = meta.get("machine")
    if not isinstance(was, dict):
        return
    here = results.machine_metadata()
    if machine_identity(was) != machine_identity(here):
        raise RtbenchError(f"{out} was measured on {was.get('label')}; this machine is {here['label']}: "
                           "resume it on that machine, or choose another --out")


def _done_cells(out: Path, stream) -> set:
    """Identities of the cells with a whole, valid record in cells/. A file that is not one
    (truncated, empty, not a record: NAME.corrupt; a record failing rtbench.schema, e.g. a
    frame_ms of "fast" or -1e308: NAME.invalid) is moved aside, said once, and measured again."""
    good, bad = results.read_cells(out, warn=False)
    if bad and stream is not None:
        for b in bad:
            try:
                b.path.replace(b.path.with_name(b.path.name + b.suffix))
            except OSError:
                pass
        suffixes = " or ".join(sorted({b.suffix for b in bad}))
        first = f"{bad[0].path.name}: {bad[0].why}"
        stream.write(f"note: {len(bad)} cell {'file is' if len(bad) == 1 else 'files are'} not a whole valid record "
                     f"({first}{f', and {len(bad) - 1} more' if len(bad) > 1 else ''}): moved aside "
                     f"as {suffixes}, measured again\n")
    return {i for i in (identity_of(rec["cell"]) for _, rec in good) if i is not None}


def check(summary: dict) -> None:
    """Raise for what should make `rtbench run` exit non-zero (after everything is written)."""
    if summary["check_failures"]:
        raise AgreementError(" | ".join(summary["check_failures"]))
    if summary["failures"]:
        raise RtbenchError(f"{len(summary['failures'])} cells failed: "
                           + " | ".join(f"{f['cell']}: {f['error']}" for f in summary["failures"][:5]))
