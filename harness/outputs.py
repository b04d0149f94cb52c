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

from . import kinds, results


def make(run) -> tuple[dict, dict]:
    """(tables {name: DataFrame}, figures {name: Path}) of the run folder, written into it."""
    run = Path(run)
    results.write_tables(run)
    data = results.Run(run)
    tables = dict(data.tables)
    for k in kinds.every():
        for name, df in k.tables(data).items():
            if df is not None and not df.empty:
                results.write_csv(run / f"{name}.csv", df, index=_has_index(df))
                tables[name] = df
    figures: dict = {}
    for k in kinds.every():
        try:
            figures.update(k.figures(data, tables, run / "figures"))
        except Exception as e:  # noqa: BLE001  a figure that cannot be drawn must not cost the tables
            print(f"rtbench: warning: {k.name}'s figures not drawn: {type(e).__name__}: "
                  f"{str(e).splitlines()[0][:200] if str(e) else ''}", file=sys.stderr)
    from . import plots  # the thesis's figures, until they move into rtbench.kinds.thesis

    figures.update(plots.write_all(run))
    return tables, figures


def _has_index(df) -> bool:
    """A table indexed by something that means a thing (Table A.1's triangles) keeps its index."""
    return df.index.name is not None
