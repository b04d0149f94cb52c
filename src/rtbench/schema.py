"""What a cell file's record must be: the one check every loader of cells/KEY.json calls
(rtbench.results.read_cell), so that a wrong-typed or impossible value sets its cell aside to
be measured again instead of crashing a report or entering a table.

A record is {"cell": {...}, "tables": {name: [row, ...]}, "seconds", "git", "state"}. A row's
values are checked by their column's name, in every table:

  times     *_ms, *_s (not *_per_s)        absent/null, or a finite number >= 0
  frame_ms  of a "samples" row             a finite number > 0 (every timed frame has one)
  counts    COUNTS                         absent/null, or a whole number >= 0 (width, height >= 1)
  rates     *_per_s, fps, *_fps            absent/null, or a finite number >= 0
  sizes     *_bytes                        absent/null, or a finite number >= 0 (a median may be x.5)
  names     NAMES                          absent/null, or text
"""

from __future__ import annotations

import math
import numbers

COUNTS = frozenset({"triangles", "rays", "nodes_visited", "tris_tested", "hits", "shadow_rays", "repeat", "round",
                    "width", "height", "frames", "steps", "dropped", "warmup", "repeats", "spp", "depth"})
POSITIVE = frozenset({"width", "height"})
NAMES = frozenset({"experiment", "kind", "backend", "scene", "block"})
CELL_TEXT = ("experiment", "kind", "backend", "scene")


class Invalid(ValueError):
    """A record that is not what a measurement can be; str(): where and what, one line."""


class NotWhole(Invalid):
    """Not a whole record at all: not an object, no cell, no tables or no rows (a cut file)."""


def _show(v) -> str:
    s = repr(v)
    return s if len(s) <= 40 else s[:37] + "..."


def _is_number(v) -> bool:
    """An int or float, numpy's included (a record checked before it is written holds them)."""
    return isinstance(v, numbers.Real) and type(v).__name__ not in ("bool", "bool_")


def _time(name: str) -> bool:
    return name.endswith("_ms") or (name.endswith("_s") and not name.endswith("_per_s"))


def _rate(name: str) -> bool:
    return name.endswith("_per_s") or name == "fps" or name.endswith("_fps")


def _count(name: str) -> bool:
    return name in COUNTS


def _size(name: str) -> bool:
    return name.endswith("_bytes")


def check_value(name: str, v, where: str, required_positive: bool = False) -> None:
    """Raise Invalid where ``v`` cannot be a value of the column ``name``."""
    if v is None:
        if required_positive:
            raise Invalid(f"{where}: {name} is missing")
        return
    if name in NAMES:
        if not isinstance(v, str):
            raise Invalid(f"{where}: {name} is {_show(v)}, not text")
        return
    kind = ("time" if _time(name) else "rate" if _rate(name) else "count" if _count(name)
            else "size" if _size(name) else None)
    if kind is None:
        return
    if not _is_number(v):
        raise Invalid(f"{where}: {name} is {_show(v)}, not a number")
    if not math.isfinite(v):
        raise Invalid(f"{where}: {name} is {_show(v)}, not a finite number")
    if kind == "count":
        if v != math.floor(v) or v < (1 if name in POSITIVE else 0):
            least = 1 if name in POSITIVE else 0
            raise Invalid(f"{where}: {name} is {_show(v)}, not a whole number >= {least}")
    elif required_positive and v <= 0:
        raise Invalid(f"{where}: {name} is {_show(v)}; a frame takes more than 0 ms")
    elif v < 0:
        raise Invalid(f"{where}: {name} is {_show(v)}; a {kind} is never negative")


def check_record(rec) -> None:
    """Raise Invalid (one line) where ``rec`` is not a cell's record a measurement can have made."""
    if not isinstance(rec, dict):
        raise NotWhole(f"not a record (a JSON object expected, got {type(rec).__name__})")
    cell = rec.get("cell")
    if not isinstance(cell, dict):
        raise NotWhole("no 'cell' object")
    for k in CELL_TEXT:
        if not isinstance(cell.get(k), str) or not cell[k]:
            raise Invalid(f"cell: {k} is {_show(cell.get(k))}, not a name")
    for k in ("width", "height"):
        if k not in cell:
            raise Invalid(f"cell: {k} is missing")
    for k, v in cell.items():
        if k in NAMES or k in COUNTS:
            check_value(k, v, "cell")
    if "seconds" in rec:
        check_value("seconds_s", rec["seconds"], "record")
    for k in ("git", "state"):
        if rec.get(k) is not None and not isinstance(rec[k], dict):
            raise Invalid(f"'{k}' is {_show(rec[k])}, not an object")
    _check_state(rec.get("state") or {})
    tables = rec.get("tables")
    if not isinstance(tables, dict):
        raise NotWhole("no 'tables' object")
    if not any(isinstance(r, list) and r for r in tables.values()):
        raise NotWhole("its tables hold no rows")
    for name, rows in tables.items():
        if not isinstance(rows, list):
            raise Invalid(f"table {name} is {_show(rows)}, not a list of rows")
        for i, row in enumerate(rows):
            where = f"{name} row {i + 1}"
            if not isinstance(row, dict):
                raise Invalid(f"{where} is {_show(row)}, not an object")
            for k, v in row.items():
                check_value(k, v, where, required_positive=(name == "samples" and k == "frame_ms"))
            if name == "samples" and "frame_ms" not in row:
                raise Invalid(f"{where}: frame_ms is missing")


def _check_state(state: dict) -> None:
    """The machine's state at the cell's start and end (rtbench.machine.snapshot): objects where
    the report reads objects, a list of reasons where it reads one."""
    for when, snap in state.items():
        if snap is None:
            continue
        if not isinstance(snap, dict):
            raise Invalid(f"state {when} is {_show(snap)}, not an object")
        for part in ("cpu", "gpu"):
            if snap.get(part) is not None and not isinstance(snap[part], dict):
                raise Invalid(f"state {when} {part} is {_show(snap[part])}, not an object")
        reasons = (snap.get("gpu") or {}).get("throttle_reasons")
        if reasons is not None and not (isinstance(reasons, list) and all(isinstance(r, str) for r in reasons)):
            raise Invalid(f"state {when} gpu throttle_reasons is {_show(reasons)}, not a list of names")


def problem(rec) -> str | None:
    """check_record's line, or None for a valid record."""
    try:
        check_record(rec)
    except Invalid as e:
        return str(e)
    return None

