"""The one runner: experiments (data, experiments/*.toml) expanded into cells, each cell measured
by its experiment's kind function, finished cells kept for resume.

A cell is one (experiment, backend, scene, resolution, block) combination. Cells are run grouped
by scene so that each scene is loaded and its BVH built once, prepared once per backend and freed
before the next. A finished cell is one atomically written file under cells/; re-running into the
same folder skips those, so a run killed at any moment resumes where it stopped.

Adding an experiment: a .toml file; a new way of measuring: one function in KINDS.
"""

from __future__ import annotations

import fcntl
import gc
import os
import re
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

from rtbench import experiments as exps
from . import plots, results
from .core.errors import AgreementError, RtbenchError

from rtbench.tracers import REFERENCE  # the default reference: a setting, not a behaviour


@dataclass
class Cell:
    experiment: str
    kind: str
    backend: str
    scene: str
    width: int
    height: int
    block: str = ""
    repeats: int = 5
    warmup: int = 1
    render: bool = False  # keep the frame as a PNG (Figures 5.2/5.3)
    round: int = 0  # --rounds K: the cell's K measurements are rounds 0 .. K-1, one cells/ file each

    @property
    def key(self) -> str:
        parts = [self.experiment, self.backend, self.scene, f"{self.width}x{self.height}", self.block or "-"]
        parts += [f"round{self.round}"] if self.round else []  # round 0 keeps the key runs had before rounds
        return "__".join(re.sub(r"[^A-Za-z0-9.+-]", "_", p) for p in parts)

    @property
    def label(self) -> str:
        b = f" block {self.block}" if self.block else ""
        r = f" (round {self.round + 1})" if self.round else ""
        return f"{self.experiment}: {self.backend} {self.scene} {self.width}x{self.height}{b}{r}"

    @property
    def cost(self) -> float:
        """Relative cost, for the time-left estimate: pixels times frames."""
        return self.width * self.height * (self.repeats + self.warmup) * (3 if self.kind == "regression" else 1)


@dataclass
class Context:
    """What a kind function sees: the cell, its scene and BVH, the backend and its prepared scene."""

    cell: Cell
    scene: object
    bvh: object
    backend: object
    out: Path
    _prep: dict = field(default_factory=dict)
    _ref: dict = field(default_factory=dict)
    _memo: dict = field(default_factory=dict)  # per-run figures a kind computes once (edge leaks)

    def prepared(self):
        if self.backend.name not in self._prep:
            bvh = None if self.backend.own_bvh else self.bvh
            self._prep.clear()  # one backend's copy of the scene at a time
            _free_gpu()
            self._prep[self.backend.name] = self.backend.prepare(self.scene, bvh=bvh)
        return self._prep[self.backend.name]

    def reference(self):
        from rtbench import tracers
        if "r" not in self._ref:
            self._ref["r"] = tracers.get(REFERENCE)
        return self._ref["r"]


# ---------------------------------------------------------------- kinds

def _num(d, k):
    v = d.get(k)
    return float(v) if v is not None else None


def per_s(n, ms):
    return n / (ms / 1e3) if ms and ms > 0 else None


def sample_row(ctx, prep, repeat: int, fr) -> dict:
    """One tidy samples.csv row: a timed frame of a cell (kinds add their own columns)."""
    c, b = ctx.cell, ctx.backend
    t, k = fr.timings, fr.counters
    ms = float(t["frame_ms"])
    return {
        "experiment": c.experiment, "backend": b.name, "kind": b.kind, "scene": c.scene,
        "triangles": ctx.scene.n_triangles, "width": c.width, "height": c.height, "block": c.block,
        "repeat": repeat, "frame_ms": ms, "gpu_ms": ms if b.kind == "gpu" else None,
        "build_ms": _num(prep.timings, "build_ms"), "upload_ms": _num(prep.timings, "upload_ms"),
        "download_ms": _num(t, "download_ms"), "end_to_end_ms": _num(t, "end_to_end_ms"),
        "rays": fr.rays, "nodes_visited": k.get("nodes_visited"), "tris_tested": k.get("tris_tested"),
        "hits": k.get("hits"), "shadow_rays": k.get("shadow_rays"),
        "rays_per_s": per_s(fr.rays, ms), "fps": 1e3 / ms if ms > 0 else None,
    }


def kind_fps(ctx: Context) -> dict:
    """Warm-up frames, then timed frames; one samples row per timed frame."""
    from .core.camera import frame
    from .core.imageio import save_png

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
            save_png(d / f"{b.name}__{c.scene.replace(':', '_')}__{c.width}x{c.height}.png", fr.image)
        return {"samples": rows}
    finally:
        if c.block:
            b.block = old_block


def kind_regression(ctx: Context) -> dict:
    """rtbench.core.compare.compare against Embree: agreement figures and speed ratio, one row."""
    from .core.compare import compare

    c = ctx.cell
    ctx._prep.clear()  # compare prepares its own copies
    res = compare(ctx.backend, ctx.reference(), ctx.scene, c.width, c.height, bvh=ctx.bvh, repeats=c.repeats)
    row = {k: v for k, v in res.items() if not k.endswith("_rays_per_s") or k.startswith(("backend", "reference"))}
    row["experiment"] = c.experiment
    row["speed_ratio"] = (res["backend_rays_per_s"] / res["reference_rays_per_s"]
                          if res.get("reference_rays_per_s") else None)
    row["failures"] = "; ".join(res["failures"])
    # watertightness as a measured column (issue 7): rays aimed at shared edges and vertices that
    # got through, beside Embree's own; once per backend and scene (not per resolution)
    from .core.numerics import leaks

    for b, bvh in ((ctx.backend, ctx.bvh), (ctx.reference(), None)):
        key = ("leaks", b.name, c.scene)
        if key not in ctx._memo:
            ctx._memo[key] = leaks(b, b.prepare(ctx.scene, bvh=bvh), ctx.scene)
    row["edge_leaks"], row["edge_rays"] = ctx._memo[("leaks", ctx.backend.name, c.scene)]
    row["ref_edge_leaks"] = ctx._memo[("leaks", ctx.reference().name, c.scene)][0]
    return {"regression": [row]}


KINDS = {"fps": kind_fps, "regression": kind_regression}


def _more_kinds():
    from . import peer_kinds  # issue 5: peers and scaling

    KINDS["peers"] = peer_kinds.kind_peers
    from .profile import kind_profile  # issue 6: ncu, as `rtbench profile` does

    KINDS["profile"] = kind_profile
    from .core.refine import kind_refine  # chapter 6's coarse-to-fine outlook

    KINDS["refine"] = kind_refine


_more_kinds()


# ---------------------------------------------------------------- expanding experiments

def _parse_res(s: str) -> tuple[int, int]:
    m = re.fullmatch(r"(\d+)x(\d+)", str(s))
    if not m:
        raise RtbenchError(f"resolution '{s}' is not WxH")
    return int(m.group(1)), int(m.group(2))


def _scenes(spec: dict, models_dir) -> list[str]:
    from .core.models import available_models

    out = []
    for s in spec.get("scenes", []):
        if s == "models:*":  # every model found, those named elsewhere in the list excepted
            out += [m for m in available_models(models_dir) if m not in spec["scenes"]]
        else:
            out.append(s)
    return out


# Kinds that check or profile rather than time: measured in the first round only.
ONCE_KINDS = {"regression", "profile"}


def plan(names, backends, quick=False, repeats=None, models_dir=None, rounds=1):
    """(cells, notes): every cell of the experiments for the usable backends, and why some are not run.
    ``rounds`` K > 1: every timed cell K times, round-major (all cells, then all again), so that
    between-round variance (drift, another process, a throttled spell) is measured, not only the
    back-to-back frames of one cell."""
    cells, notes = [], []
    for spec in exps.expand(names, quick):
        kind = spec.get("kind")
        if kind not in KINDS:
            what = "no kind given" if kind is None else f"unknown kind '{kind}'"
            raise RtbenchError(f"experiment '{spec['name']}': {what}; valid: {', '.join(KINDS)}")
        allowed = spec.get("backends")
        bs = [b for b in backends if allowed is None or b in allowed]
        if kind == "regression":
            if REFERENCE not in backends:
                notes.append(f"{spec['name']}: skipped, needs the reference backend '{REFERENCE}'")
                continue
            bs = [b for b in bs if b != REFERENCE]
        if not bs:
            notes.append(f"{spec['name']}: skipped, needs {' or '.join(allowed or ['another backend'])} "
                         f"(available here: {', '.join(backends) or 'none'})")
            continue
        res = [_parse_res(r) for r in spec.get("resolutions", [])]
        renders = {_parse_res(r) for r in spec.get("renders", [])}
        blocks = spec.get("blocks", [""])
        for blk in blocks:
            if blk and not re.fullmatch(r"\d+x\d+", blk):
                raise RtbenchError(f"experiment '{spec['name']}': block '{blk}' is not BXxBY")
        for scene in _scenes(spec, models_dir):
            for w, h in res:
                for b in bs:
                    for blk in blocks:
                        cells.append(Cell(spec["name"], kind, b, scene, w, h, blk,
                                          int(repeats or spec.get("repeats", 5)), int(spec.get("warmup", 1)),
                                          (w, h) in renders))
    cells = [replace(c, round=r) for r in range(rounds) for c in cells if r == 0 or c.kind not in ONCE_KINDS]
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
    if int(rounds) < 1:
        raise RtbenchError(f"--rounds must be 1 or more, got {rounds}")
    cells, notes = plan(names, usable, quick, repeats, models_dir, int(rounds))
    return usable, skipped, cells, notes


def resolve_backends(requested: str | None):
    """(usable, skipped {name: why}); default: every backend available here."""
    from rtbench import tracers
    names = [n.strip() for n in requested.split(",") if n.strip()] if requested else tracers.names()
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
    """An flock on OUT/.lock: a second run into the same folder refuses at once. The kernel drops
    the lock when the process dies, so a killed run never leaves the folder locked."""

    def __init__(self, out: Path):
        self.path = out / ".lock"
        self.f = None

    def __enter__(self):
        self.f = open(self.path, "a+", encoding="utf-8")
        try:
            fcntl.flock(self.f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self.f.seek(0)
            who = self.f.read().strip() or "another process"
            self.f.close()
            raise RtbenchError(f"{self.path.parent}: another rtbench run ({who}) is writing into this folder; "
                               "wait for it or choose another --out") from None
        self.f.seek(0)
        self.f.truncate()
        self.f.write(f"pid {os.getpid()}")
        self.f.flush()
        return self

    def __exit__(self, *a):
        fcntl.flock(self.f, fcntl.LOCK_UN)
        self.f.close()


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

    def line(self, current: str) -> str:
        el = time.perf_counter() - self.t0
        frac = self.cost_done / self.cost_total
        left = "?" if self.cost_done == 0 else _hms(el / frac - el)
        n = int(self.width * self.done / max(self.total, 1))
        return (f"[{'#' * n}{'.' * (self.width - n)}] {self.done}/{self.total} cells, "
                f"{_hms(el)} elapsed, ~{left} left | {current}")

    def show(self, current: str):
        s = self.line(current)
        if self.tty:
            self.stream.write("\r\033[K" + s)
        else:
            self.stream.write(s + "\n")
        self.stream.flush()

    def step(self, cell: Cell):
        self.done += 1
        self.cost_done += cell.cost

    def close(self):
        if self.tty:
            self.stream.write("\n")
        self.stream.flush()


# ---------------------------------------------------------------- the run

def _why(e: Exception) -> str:
    """One line: an RtbenchError's own message, else the exception's type and first line."""
    if isinstance(e, RtbenchError):
        return str(e)
    first = str(e).splitlines()[0][:300] if str(e) else ""
    return f"{type(e).__name__}: {first}" if first else type(e).__name__


def _load():
    """1-minute load average (other work on the machine skews CPU timings: the report says so)."""
    try:
        return round(os.getloadavg()[0], 2)
    except OSError:
        return None


def _free_gpu():
    gc.collect()
    cp = sys.modules.get("cupy")
    if cp is not None:
        try:
            cp.get_default_memory_pool().free_all_blocks()
            cp.get_default_pinned_memory_pool().free_all_blocks()
        except Exception:
            pass


def run(names, out, backends=None, quick=False, repeats=None, models_dir=None, argv=None,
        stream=None, builder="binned", scheduler=None, workers=None, rounds=1) -> dict:
    """Run the experiments into ``out``; returns {"cells", "ran", "kept", "failures", "regression_failures", "notes"}.
    ``scheduler``: run the cells as Dask tasks instead ("local" or a scheduler's address;
    rtbench.distributed), written here as they finish, resumable the same way."""
    from .core.bvh import build
    from .core.scenes import load_scene

    from rtbench import tracers
    out = Path(out)
    usable, skipped, cells, notes = prepare_run(names, backends, quick, repeats, models_dir, builder, rounds)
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
        if meta_path.is_file():
            meta = results.read_json(meta_path)
            if meta.get("schema_version") != results.SCHEMA_VERSION:
                raise RtbenchError(f"{out}: holds results of schema {meta.get('schema_version')}; choose another --out")
            # Resuming with other settings would mix cells of different meaning in one table.
            was = (bool(meta.get("quick")), meta.get("repeats_override"))
            if was != (bool(quick), repeats):
                def say(q, r):
                    return ("--quick" if q else "no --quick") + (f", --repeats {r}" if r else "")
                raise RtbenchError(f"{out} was run with {say(*was)}; resume it with the same, "
                                   f"or choose another --out for {say(bool(quick), repeats)}")
        else:
            meta = results.new_metadata(argv, list(names), usable, skipped, quick, repeats)
        meta["invocations"].append({"command": " ".join(argv), "start": results.now(), "load_start": _load()})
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

        todo = [c for c in cells if not (out / "cells" / f"{c.key}.json").is_file()]
        kept = len(cells) - len(todo)
        if kept:
            stream.write(f"resuming {out}: {kept} of {len(cells)} cells already done\n")
        by_scene: dict[tuple, list[Cell]] = {}  # (round, scene): a round's scenes before the next round's
        for c in todo:
            by_scene.setdefault((c.round, c.scene), []).append(c)
        prog = Progress(todo, stream)
        live, refs, memo = {}, {}, {}
        failures = []
        try:
            if scheduler:
                from . import distributed

                failures, info = distributed.run_runner_cells(todo, out, prog, models_dir=models_dir, builder=builder,
                                                              scheduler=scheduler, workers=workers)
                meta["dask"] = info
                by_scene = {}  # done
            for (_round, spec), group in by_scene.items():
                prog.show(f"loading {spec}")
                try:
                    scene = load_scene(spec, models_dir)
                    bvh = (build(scene, builder) if any(not tracers.declared(c.backend, "own_bvh", False) for c in group)
                           else None)
                except Exception as e:  # noqa: BLE001  one scene that cannot load must not end the run
                    for c in group:
                        failures.append({"cell": c.label, "error": _why(e)})
                        prog.step(c)
                    continue
                group.sort(key=lambda c: usable.index(c.backend))
                ctx = None
                for c in group:
                    prog.show(c.label)
                    if c.backend not in live:
                        live[c.backend] = tracers.get(c.backend)
                        meta.setdefault("backend_info", {})[c.backend] = live[c.backend].describe()
                    if ctx is None or ctx.backend is not live[c.backend]:
                        ctx = Context(c, scene, bvh, live[c.backend], out, _ref=refs, _memo=memo)
                    ctx.cell = c
                    t0 = time.perf_counter()
                    try:
                        tables = KINDS[c.kind](ctx)
                    except Exception as e:  # noqa: BLE001  a backend's crash fails its cell, not the run
                        failures.append({"cell": c.label, "error": _why(e)})
                        ctx._prep.clear()
                        prog.step(c)
                        continue
                    results.write_json(out / "cells" / f"{c.key}.json",
                                       {"cell": c.__dict__, "seconds": time.perf_counter() - t0, "tables": tables})
                    prog.step(c)
                ctx = None
                del scene, bvh
                _free_gpu()
            prog.show("writing tables")
        finally:
            prog.close()
            for b in [*live.values(), *refs.values()]:
                b.close()
            meta["failures"] = failures
            meta["end"] = results.now()
            meta["invocations"][-1]["end"] = meta["end"]
            meta["invocations"][-1]["load_end"] = _load()
            results.write_json(meta_path, meta)
            results.write_tables(out)
            plots.write_all(out)
        reg = results.cell_frames(out).get("regression")
        bad = [] if reg is None or reg.empty else [
            f"{r.backend} {r.scene} {r.width}x{r.height}: {r.failures}" for r in reg.itertuples() if not r.passed]
    return {"cells": len(cells), "ran": len(todo) - len(failures), "kept": kept, "failures": failures,
            "regression_failures": bad, "notes": notes, "skipped": skipped}


def check(summary: dict) -> None:
    """Raise for what should make `rtbench run` exit non-zero (after everything is written)."""
    if summary["regression_failures"]:
        raise AgreementError("embree-regression: " + " | ".join(summary["regression_failures"]))
    if summary["failures"]:
        raise RtbenchError(f"{len(summary['failures'])} cells failed: "
                           + " | ".join(f"{f['cell']}: {f['error']}" for f in summary["failures"][:5]))
