"""A run's cells in one compressed columnar file, RUN/cells.npz, in place of RUN/cells/*.json.

A finished run's cell files are thousands of small JSON files; ``compact(RUN)`` packs their
records into one numpy ``savez_compressed`` archive (no pickles) and removes what is rebuilt from
them (cells/, samples.csv, figures/). ``read(RUN)`` gives back the very records the cell files held,
so every reader of cells (rtbench.results.read_cells: reports, compare-runs, export, load_run)
reads a compacted run as it read the folder before.

The archive: ``manifest`` (JSON: format, tables, columns) and one array per column. Columns:
  cell      the records' "cell" objects, one row per cell
  record    the rest of each record but its tables ("seconds", "git", "state", ...), and
            ``__file`` (the cell file's name) and ``__tables`` (its table names, in order)
  T:NAME    every row of table NAME of every cell, and ``__cell`` (the row's cell, by index)
A column is its values (bool, int64, float64, dictionary-coded strings, or JSON text for anything
else) and, where some rows lack the key or hold null, a presence code per row, so that each row
comes back with the same keys, in the same order, holding the same values.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from .core.errors import RtbenchError

FILE = "cells.npz"
FORMAT = "rtbench-cells/1"
ABSENT, NULL, VALUE = 0, 1, 2
# rebuilt from the cells by `rtbench report` (rtbench.outputs), so a compacted run does not keep them
REBUILT = ("samples.csv", "figures")
# what a run measured as images (Figures 5.2/5.3, the effects' cases): not rebuilt; --drop-images
IMAGES = ("renders", "effects")


def path(run) -> Path:
    return Path(run) / FILE


# ---------------------------------------------------------------- columns

def _kind(values: list) -> str:
    types = {type(v) for v in values}
    if not types:
        return "f"
    if types == {bool}:
        return "b"
    if types == {int} and all(-2 ** 63 <= v < 2 ** 63 for v in values):
        return "i"
    if types <= {int, float} and all(type(v) is float or abs(v) <= 2 ** 53 for v in values):
        return "f" if types == {float} else "n"  # n: floats and ints, told apart by a mask
    if types == {str} and not any(v.endswith("\x00") for v in values):  # numpy's U drops trailing NULs
        return "s"
    return "j"


def _put(arrays: dict, manifest_cols: list, name: str, column: list) -> None:
    """Adds one column (a list of values, ``...`` where a row lacks the key) to ``arrays``."""
    key = f"a{len(arrays)}"
    code = np.array([ABSENT if v is ... else NULL if v is None else VALUE for v in column], np.uint8)
    values = [v for v in column if v is not ... and v is not None]
    kind = _kind(values)
    entry = {"name": name, "kind": kind, "key": key}
    if (code != VALUE).any():
        arrays[f"{key}p"] = code
        entry["presence"] = True
    if kind == "b":
        arrays[key] = np.array(values, bool)
    elif kind == "i":
        arrays[key] = np.array(values, np.int64)
    elif kind in ("f", "n"):
        arrays[key] = np.array(values, np.float64)
        if kind == "n":
            arrays[f"{key}m"] = np.array([type(v) is int for v in values], bool)
    else:
        text = values if kind == "s" else [json.dumps(v, allow_nan=True) for v in values]
        uniq, inverse = np.unique(np.array(text, dtype=str), return_inverse=True) if text else (np.array([], str), [])
        arrays[f"{key}u"] = uniq
        arrays[key] = np.asarray(inverse, np.int32)
    manifest_cols.append(entry)


def _get(npz, entry: dict, rows: int) -> list:
    key, kind = entry["key"], entry["kind"]
    code = npz[f"{key}p"] if entry.get("presence") else np.full(rows, VALUE, np.uint8)
    if kind in ("s", "j"):
        uniq = npz[f"{key}u"].tolist()
        vals = [uniq[i] for i in npz[key].tolist()]
        if kind == "j":
            vals = [json.loads(v) for v in vals]
    elif kind == "n":
        is_int = npz[f"{key}m"].tolist()
        vals = [int(v) if m else v for v, m in zip(npz[key].tolist(), is_int)]
    else:
        vals = npz[key].tolist()  # Python bool, int, float
    it = iter(vals)
    return [... if c == ABSENT else None if c == NULL else next(it) for c in code.tolist()]


def _columns(rows: list[dict]) -> dict[str, list]:
    """{key: one value per row (``...`` where absent)}, keys in the order they first appear."""
    names: dict[str, None] = {}
    for r in rows:
        names.update(dict.fromkeys(r))
    return {n: [r.get(n, ...) for r in rows] for n in names}


def _table(arrays: dict, manifest: dict, name: str, rows: list[dict], extra: dict | None = None) -> None:
    cols = _columns(rows)
    entry = {"rows": len(rows), "columns": []}
    for n, col in {**cols, **(extra or {})}.items():
        _put(arrays, entry["columns"], n, col)
    manifest["tables"][name] = entry


def _rows(npz, entry: dict, skip=()) -> tuple[list[dict], dict]:
    n = entry["rows"]
    rows: list[dict] = [{} for _ in range(n)]
    extra = {}
    for c in entry["columns"]:
        vals = _get(npz, c, n)
        if c["name"] in skip:
            extra[c["name"]] = vals
            continue
        for r, v in zip(rows, vals):
            if v is not ...:
                r[c["name"]] = v
    return rows, extra


# ---------------------------------------------------------------- records <-> bytes

def pack(records: list[tuple[str, dict]]) -> bytes:
    """The archive's bytes for ``[(cell file name, record)]``."""
    arrays: dict = {}
    manifest: dict = {"format": FORMAT, "tables": {}}
    _table(arrays, manifest, "cell", [rec["cell"] for _, rec in records])
    rest = [{k: v for k, v in rec.items() if k not in ("cell", "tables")} for _, rec in records]
    _table(arrays, manifest, "record", rest, {"__file": [name for name, _ in records],
                                              "__tables": [list(rec["tables"]) for _, rec in records]})
    names: dict[str, None] = {}
    for _, rec in records:
        names.update(dict.fromkeys(rec["tables"]))
    for t in names:
        rows, owner = [], []
        for i, (_, rec) in enumerate(records):
            for r in rec["tables"].get(t) or []:
                rows.append(r)
                owner.append(i)
        _table(arrays, manifest, f"T:{t}", rows, {"__cell": owner})
    arrays["manifest"] = np.array(json.dumps(manifest))
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return buf.getvalue()


def unpack(source) -> list[tuple[str, dict]]:
    """``[(cell file name, record)]`` from an archive (a path or bytes), in the order packed."""
    try:
        with np.load(io.BytesIO(source) if isinstance(source, bytes) else source, allow_pickle=False) as npz:
            manifest = json.loads(str(npz["manifest"]))
            if manifest.get("format") != FORMAT:
                raise RtbenchError(f"{source}: cells in format {manifest.get('format')!r}; this rtbench reads {FORMAT}")
            t = manifest["tables"]
            cells, _ = _rows(npz, t["cell"])
            rest, extra = _rows(npz, t["record"], skip=("__file", "__tables"))
            tables = {name[2:]: _rows(npz, e, skip=("__cell",)) for name, e in t.items() if name.startswith("T:")}
    except RtbenchError:
        raise
    except (OSError, ValueError, KeyError, TypeError, IndexError, StopIteration) as e:
        raise RtbenchError(f"{source}: not a readable {FILE} ({type(e).__name__}: {str(e)[:160]})") from None
    records = []
    for i, (cell, r) in enumerate(zip(cells, rest)):
        records.append((extra["__file"][i], {"cell": cell, **r, "tables": {n: [] for n in extra["__tables"][i]}}))
    for name, (rows, owner) in tables.items():
        for row, i in zip(rows, owner["__cell"]):
            records[i][1]["tables"][name].append(row)
    return records


def read(run) -> list[tuple[Path, dict]]:
    """[(RUN/cells/NAME, record)] of a compacted run (its cells.npz), or [] where it has none."""
    p = path(run)
    if not p.is_file():
        return []
    return [(Path(run) / "cells" / name, rec) for name, rec in unpack(p)]
