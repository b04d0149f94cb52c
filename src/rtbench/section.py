"""A report section: a title, an anchor and a list of blocks, the one shape every kind's
sections() returns and rtbench.report renders (HTML and PDF)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path


@dataclass
class Section:
    title: str
    anchor: str
    blocks: list = field(default_factory=list)  # ("p", text) | ("table", name, df, caption) | ("figure", name, path, caption) | ("pre", text)
    appendix: bool = False  # shown after the run's other tables (More tables), before the machine
    lead: bool = False  # shown first, before "About this run" (the headline)

    def p(self, text):
        self.blocks.append(("p", text))

    def table(self, name, df, caption):
        if df is not None and not df.empty:
            self.blocks.append(("table", name, df, caption))

    def figure(self, name, path, caption):
        if path is not None and Path(path).is_file():
            self.blocks.append(("figure", name, Path(path), caption))

    def pre(self, text):
        self.blocks.append(("pre", text))

    def tables(self) -> set[str]:
        """The names of the tables it shows."""
        return {b[1] for b in self.blocks if b[0] == "table"}
