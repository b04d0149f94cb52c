"""The experiment-kind protocol: what `kind = "..."` in an experiment's TOML file names.

A kind is one class in one module of rtbench.kinds, listed by one line in
rtbench.kinds.REGISTRY. It owns the whole life of its experiments' data:

    name                           the TOML's ``kind``
    measure(ctx) -> {table: rows}  one cell (rtbench.cells.Context: cell, scene, BVH, backend,
                                   run folder); rows are plain dicts. They are kept in
                                   cells/KEY.json; a table "samples" (timed frames, see
                                   sample_row) feeds samples.csv and summary.csv, any other table
                                   is written as RUN/<table>.csv as it is.
    tables(run) -> {name: DataFrame}         what it derives from the run (RUN/<name>.csv)
    figures(run, tables, out) -> {name: Path}  PNGs it draws into ``out`` (RUN/figures/)
    sections(run, tables, figures) -> [Section]  its part of the report (rtbench.section)

``run`` is rtbench.results.Run (the folder, metadata, cell tables at full precision, samples,
summary); ``tables`` and ``figures`` are everything every kind made (the tables as their CSVs
hold them), so a section may show another kind's. Every method but measure has a default that
does nothing, so a new kind starts as one method.

Planning hooks, with defaults: ``plan_backends(spec, backends)`` picks the backends an
experiment runs on (and may say why it is skipped); ``cost`` weighs a cell for the time-left
estimate; ``once`` keeps it out of rounds after the first (`run --rounds`); ``builds_bvh``
says measure() builds its own BVHs (the cell loop builds none); ``options`` names the experiment
keys beyond the axes that the kind reads (each cell carries their values, ``Cell.options``;
``option_values`` the values each may take); ``failed(frames)`` lists, one line each naming its
experiment, what in the measured tables fails a check (`rtbench run` then exits non-zero).

The runner only measures; `rtbench run` and `rtbench report` make the tables, figures and
sections afterwards (rtbench.outputs), from the cells, so a report always matches them.
"""

from __future__ import annotations

from pathlib import Path


class Kind:
    name: str = ""
    cost: float = 1.0  # relative cost of a cell (x pixels x frames), for the time-left estimate
    once: bool = False  # a check or a profile, not a timing: measured in the first round only
    builds_bvh: bool = False  # measure() builds (and times) its BVHs itself: the cell loop builds none
    options: tuple[str, ...] = ()  # experiment keys this kind reads, handed to each cell (Cell.options)

    def measure(self, ctx) -> dict[str, list[dict]]:
        raise NotImplementedError

    def option_values(self, key: str) -> tuple[str, ...]:
        """The values an experiment may list under ``key`` (one of ``options``)."""
        return ()

    def plan_backends(self, spec: dict, backends: list[str]) -> tuple[list[str], str | None]:
        """(the backends of ``backends`` this experiment runs on, a note why it is skipped or None)."""
        allowed = spec.get("backends")
        return [b for b in backends if allowed is None or b in allowed], None

    def tables(self, run) -> dict:
        return {}

    def figures(self, run, tables: dict, out: Path) -> dict:
        return {}

    def sections(self, run, tables: dict, figures: dict) -> list:
        return []

    def failed(self, frames: dict) -> list[str]:
        return []


# ---------------------------------------------------------------- helpers for measuring

def num(d, k):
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
        "build_ms": num(prep.timings, "build_ms"), "upload_ms": num(prep.timings, "upload_ms"),
        "download_ms": num(t, "download_ms"), "end_to_end_ms": num(t, "end_to_end_ms"),
        "rays": fr.rays, "nodes_visited": k.get("nodes_visited"), "tris_tested": k.get("tris_tested"),
        "hits": k.get("hits"), "shadow_rays": k.get("shadow_rays"),
        "rays_per_s": per_s(fr.rays, ms), "fps": 1e3 / ms if ms > 0 else None,
        # the BVH the frame ran on, where rtbench built it (issue 18: computed, and dropped, before)
        "bvh_bytes": (prep.bvh_stats or {}).get("bytes"), "sah_cost": (prep.bvh_stats or {}).get("sah_cost"),
    }
