"""A run folder's tables and figures, made from its cells by every experiment kind: what
`rtbench run` does after measuring and `rtbench report` before assembling (so a report always
matches the cells).

  RUN/samples.csv, summary.csv, <table>.csv   the cells' own tables (rtbench.results)
  RUN/<name>.csv                              each kind's tables(run)
  RUN/figures/<name>.png                      each kind's figures(run, tables, out)
"""

from __future__ import annotations

import sys
from pathlib import Path

import pandas as pd

from . import kinds, results


def make(run) -> tuple[dict, dict]:
    """(tables {name: DataFrame}, figures {name: Path}) of the run folder, written into it. The
    tables are handed on as read back from their CSVs, so figures and report show exactly what
    the folder holds (the CSVs keep 6 significant digits)."""
    run = Path(run)
    if results.has_cells(run):
        results.write_tables(run)
    data = results.Run(run)
    tables = {name: _read(run, name, False) if (run / f"{name}.csv").is_file() else df
              for name, df in data.tables.items()}
    for k in kinds.every():
        for name, df in k.tables(data).items():
            if df is not None and not df.empty:
                indexed = df.index.name is not None  # Table A.1's triangles: the index means a thing
                results.write_csv(run / f"{name}.csv", df, index=indexed)
                tables[name] = _read(run, name, indexed)
    figures: dict = {}
    for k in kinds.every():
        try:
            figures.update(k.figures(data, tables, run / "figures"))
        except Exception as e:  # noqa: BLE001  a figure that cannot be drawn must not cost the tables
            print(f"rtbench: warning: {k.name}'s figures not drawn: {type(e).__name__}: "
                  f"{str(e).splitlines()[0][:200] if str(e) else ''}", file=sys.stderr)
    return tables, figures


def _read(run: Path, name: str, indexed: bool) -> pd.DataFrame:
    df = results.read_csv(run / f"{name}.csv", dtype={"block": str})
    return df.set_index(df.columns[0]) if indexed and not df.empty else df
