"""`rtbench report RUN`: runs/NAME.html (one self-contained file, images inlined) and
runs/NAME.pdf (matplotlib PdfPages, tables as real text so pdftotext/pypdf read them).

Assembly only: both are drawn from one list of sections (rtbench.section): what the run is,
then every experiment kind's own sections in registry order (rtbench.kinds: the thesis's
chapter 5, Appendix A and chapter 6 first, then ours), then every table of the run folder no
section showed, then the machine and software.
"""

from __future__ import annotations

import base64
import html
import io
import json
import os
import shutil
import tempfile
import textwrap
from contextlib import contextmanager
from pathlib import Path
from string import Template

import pandas as pd

from . import __version__, kinds, outputs, results
from .core.errors import RtbenchError
from .section import Section  # noqa: F401  (rtbench.report.Section: where callers found it)

TEMPLATE = Path(__file__).with_name("report_template.html")


def _fmt(x):
    """Four significant figures, large numbers in full with separators (15,038, not 1.504e+04)."""
    if isinstance(x, float):
        if x != x:
            return ""
        if 1e4 <= abs(x) < 1e15:
            return f"{x:,.0f}"
        return f"{x:.4g}"
    return x


def about(run: Path, meta: dict) -> Section:
    """What the run is: machine, experiments, backends, what a frame's time spans, the load,
    the commits its cells were measured under, what was skipped, noted and failed."""
    machine = meta.get("machine", {})
    s = Section("About this run", "about")
    status = results.run_status(run, meta)
    if status:  # a stopped, killed or partly failed run says so first (issue 14.11)
        s.p(f"This run is {status}.")
    s.p(f"Machine: {machine.get('label', '?')}. "
        + ("These are CPU results: no GPU was in use, so the speed-ups over the thesis's GTX 1060 "
           "compare a CPU of today with a GPU of 2016." if not machine.get("gpu") else
           f"GPU in use: {machine['gpu'].get('gpu')}."))
    s.p(f"Experiments: {', '.join(meta.get('experiments', []))}{' (quick variant)' if meta.get('quick') else ''}. "
        f"Backends: {', '.join(meta.get('backends', [])) or 'none'}. FPS = 1000 / median frame time; a frame's time starts "
        "with the camera's rays made and ends with its image (GPU backends: GPU time; CPU backends: wall "
        "time). The thesis's figures (GTX 1060, from its Appendix A and chapter 6) stand beside "
        "ours in every table (columns 'thesis', 'speed-up') and as dashed lines in every plot.")
    loads = [x for inv in meta.get("invocations", []) for x in (inv.get("load_start"), inv.get("load_end")) if x is not None]
    if loads and max(loads) > (machine.get("cores") or 1):
        s.p(f"The machine was busy with other work: 1-minute load average up to {max(loads):g} on "
            f"{machine.get('cores')} cores; CPU timings are noisier and slower than on an idle machine.")
    commits = results.cell_commits(run, meta)
    notes = list(meta.get("notes", []))
    if len(commits) > 1:
        mixed = results.mixed_commits_note(commits)
        notes = [n for n in notes if not n.startswith(results.MIXED_COMMITS)]
        s.p(f"Mixed code: {mixed}. Cells of different commits are compared in the same tables.")
    for line in state_lines(run, bool(machine.get("gpu"))):
        s.p(line)
    for n, why in meta.get("skipped_backends", {}).items():
        s.p(f"Skipped backend {n}: {why}.")
    for n in notes:
        s.p(f"Note: {n}.")
    for f in meta.get("failures", []):
        s.p(f"Failed cell {f['cell']}: {f['error']}")
    return s


def _measured(st: pd.DataFrame, cols: list[str]) -> pd.Series:
    """Every recorded value of a machine-state measure (its start and end columns), as numbers."""
    return pd.concat([pd.to_numeric(st[c], errors="coerce") for c in cols if c in st.columns]).dropna()


def state_lines(run: Path, gpu_run: bool = True) -> list[str]:
    """What the machine did while the cells ran (rtbench.machine, each cell's start and end):
    the range of clocks, temperature and power, and every cell measured while throttled."""
    st = results.state_table(run)
    if st.empty:
        return []
    out = []

    def rng(cols, unit, fmt="{:.0f}"):
        v = _measured(st, cols)
        return f"{fmt.format(v.min())}-{fmt.format(v.max())} {unit}" if len(v) else None

    cpu = rng(["cpu_mhz_start", "cpu_mhz_end"], "MHz")
    gov = ", ".join(sorted({g for g in st.governor.dropna() if g})) if "governor" in st.columns else ""
    if cpu:
        out.append(f"CPU while measuring: {cpu}" + (f", governor {gov}" if gov else "") + f" ({len(st)} cells, at each "
                   "cell's start and end).")
    sm = rng(["gpu_sm_mhz_start", "gpu_sm_mhz_end"], "MHz")
    if sm:
        mx = pd.to_numeric(st.get("gpu_sm_max_mhz"), errors="coerce").dropna()
        parts = [f"SM clock {sm}" + (f" (maximum {mx.max():.0f} MHz)" if len(mx) else "")]
        for cols, unit in ((["gpu_mem_mhz_start", "gpu_mem_mhz_end"], "MHz memory clock"),
                           (["gpu_temp_c_start", "gpu_temp_c_end"], "C"), (["gpu_power_w_start", "gpu_power_w_end"], "W")):
            r = rng(cols, unit)
            if r:
                parts.append(r)
        out.append("GPU while measuring: " + ", ".join(parts) + ".")
    elif gpu_run and "gpu" in st.columns and st.gpu.str.startswith("unavailable").all():
        out.append(f"GPU state not recorded: {st.gpu.iloc[0].split(': ', 1)[-1]}.")
    hot = st[st.throttled.fillna("") != ""]
    if len(hot):
        names = [f"{r.experiment}: {r.backend} {r.scene} {r.width}x{r.height}" + (f" (round {r.round + 1})" if r.round else "")
                 + f" [{r.throttled}]" for r in hot.itertuples()]
        out.append(f"Throttled: {len(hot)} of {len(st)} cells were measured while the GPU slowed itself down "
                   f"(NVML's reasons at the cell's start or end): " + "; ".join(names[:12])
                   + (f"; and {len(names) - 12} more (every cell's state: rtbench export RUN)" if len(names) > 12 else "") + ".")
    return out


def state_summary(st: pd.DataFrame) -> pd.DataFrame:
    """Per backend: its cells, the range of each recorded measure, the cells throttled."""
    rows = []
    for b, g in st.groupby("backend", sort=False):
        row = {"backend": b, "cells": len(g)}
        for name, cols in (("CPU MHz", ["cpu_mhz_start", "cpu_mhz_end"]), ("GPU SM MHz", ["gpu_sm_mhz_start", "gpu_sm_mhz_end"]),
                           ("GPU memory MHz", ["gpu_mem_mhz_start", "gpu_mem_mhz_end"]),
                           ("GPU C", ["gpu_temp_c_start", "gpu_temp_c_end"]), ("GPU W", ["gpu_power_w_start", "gpu_power_w_end"])):
            v = _measured(g, cols)
            if len(v):
                row[name] = f"{v.min():.0f}-{v.max():.0f}"
        row["throttled cells"] = int((g.throttled.fillna("") != "").sum())
        rows.append(row)
    return pd.DataFrame(rows)


def build_sections(run: Path, meta: dict, tables: dict | None = None, figures: dict | None = None) -> list[Section]:
    """About, every kind's sections, More tables, Machine and software. ``tables`` and ``figures``
    as rtbench.outputs.make returns them (made here when not given)."""
    if tables is None or figures is None:
        tables, figures = outputs.make(run)
    data = results.Run(run)
    secs, appendix, lead = [about(run, meta)], [], []
    for k in kinds.every():
        for sec in k.sections(data, tables, figures):
            (lead if sec.lead else appendix if sec.appendix else secs).append(sec)
    secs = lead + secs

    shown = set().union(*(sec.tables() for sec in secs + appendix))
    more = [p for p in sorted(run.glob("*.csv")) if p.stem not in shown | {"samples", "summary"}]
    if more:  # tables no section shows (peers.csv, scaling.csv, refine.csv, ...)
        s = Section("More tables", "more")
        for p in more:
            s.table(p.stem, results.read_csv(p), f"{p.stem} ({p.name})")
        secs.append(s)
    secs += appendix

    s = Section("Machine and software", "machine")
    keep = {k: meta.get(k) for k in ("machine", "backend_info", "versions", "git", "commits", "command", "invocations",
                                     "start", "end", "schema_version", "quick", "repeats_override")
            if k != "commits" or meta.get(k)}
    st = results.state_table(run)
    if not st.empty:
        s.table("machine_state", state_summary(st), "The machine while each backend's cells ran (at each cell's start "
                "and end; every cell's in cells/*.json and `rtbench export RUN`): ranges, and the cells throttled")
    s.pre(json.dumps(keep, indent=2, default=str))
    secs.append(s)
    return secs


# ---------------------------------------------------------------- tables for a reader

def shown(df: pd.DataFrame) -> pd.DataFrame:
    """A table as a reader sees it: a meaningful index (triangles, resolution) becomes the first
    column, a bare row number is dropped."""
    if all(n is None for n in df.index.names):
        return df.reset_index(drop=True)
    return df.reset_index()


def numeric(col: pd.Series) -> bool:
    return pd.api.types.is_numeric_dtype(col) and not pd.api.types.is_bool_dtype(col)


def cells_text(df: pd.DataFrame) -> list[list[str]]:
    return [["" if (isinstance(v, float) and v != v) or v is None else str(_fmt(v)) for v in row]
            for row in df.itertuples(index=False)]


def html_table(name: str, df: pd.DataFrame, cap: str) -> str:
    """A table in a box that scrolls sideways when wide; numbers right-aligned, text left, no
    row-number column."""
    df = shown(df)
    cls = ["num" if numeric(df[c]) else "text" for c in df.columns]
    head = "".join(f'<th class="{k}">{html.escape(str(c))}</th>' for c, k in zip(df.columns, cls))
    rows = "\n".join("<tr>" + "".join(f'<td class="{k}">{html.escape(v)}</td>' for v, k in zip(r, cls)) + "</tr>"
                     for r in cells_text(df))
    return (f'<div class="table-wrap"><table id="table-{name}"><caption>{html.escape(cap)}</caption>\n'
            f"<thead><tr>{head}</tr></thead>\n<tbody>\n{rows}\n</tbody></table></div>")


# ---------------------------------------------------------------- HTML

def _b64(path: Path) -> str:
    return base64.b64encode(path.read_bytes()).decode()


def render_html(title: str, subtitle: str, run: Path, secs: list[Section]) -> str:
    body, toc = [], []
    for s in secs:
        toc.append(f'<li><a href="#{s.anchor}">{html.escape(s.title)}</a></li>')
        body.append(f'<h2 id="{s.anchor}">{html.escape(s.title)}</h2>')
        for b in s.blocks:
            if b[0] == "p":
                body.append(f"<p>{html.escape(b[1])}</p>")
            elif b[0] == "pre":
                body.append(f"<pre>{html.escape(b[1])}</pre>")
            elif b[0] == "table":
                _, name, df, cap = b
                body.append(html_table(name, df, cap))
            elif b[0] == "figure":
                _, name, path, cap = b
                body.append(f'<figure id="fig-{name}"><img alt="{html.escape(cap)}" '
                            f'src="data:image/png;base64,{_b64(path)}"><figcaption>{html.escape(cap)}</figcaption></figure>')
    from .results import now

    return Template(TEMPLATE.read_text(encoding="utf-8")).substitute(
        title=html.escape(title), subtitle=html.escape(subtitle), toc="\n".join(toc), body="\n".join(body),
        version=__version__, run=html.escape(str(run)), generated=now())


# ---------------------------------------------------------------- PDF

PORTRAIT, LANDSCAPE = (8.27, 11.69), (11.69, 8.27)  # A4, inches
MARGIN = 0.55
TEXT_PT, TABLE_PT, MIN_TABLE_PT, PRE_PT = 8.5, 7.0, 5.5, 6.5
EM = {"sans": 0.60, "serif": 0.50, "mono": 0.61}  # a character's mean width, in em, for wrapping and columns


class _Flow:
    """A PDF laid out as a reader expects: text flows from page to page (a new page only when the
    next block does not fit), tables are tables (a header row on every page they span, column
    rules, numbers right-aligned, text left, a landscape page where a table is too wide for a
    portrait one), figures at the page's width."""

    def __init__(self, pdf, plt):
        self.pdf, self.plt = pdf, plt
        self.fig = None
        self.size = PORTRAIT
        self.y = 0.0
        self.pending = None  # a heading not drawn yet

    # pages
    @property
    def width(self):
        return self.size[0] - 2 * MARGIN

    def left(self):
        return self.size[1] - MARGIN - self.y

    def page(self, size=None):
        self.close()
        self.size = size or self.size
        self.fig = self.plt.figure(figsize=self.size)
        self.y = MARGIN

    def need(self, h, size=None):
        """Room for ``h`` inches on this page (and this orientation, when given), else a new page;
        a heading waiting for its first block is drawn here, so that it never ends a page."""
        head = 12 * 1.5 / 72 + 0.1 if self.pending else 0.0
        if self.fig is None or (size and size != self.size) or self.left() < h + head:
            self.page(size)
        if self.pending:
            title, self.pending = self.pending, None
            self.y += 0.1
            self.text(MARGIN, self.y, title, 12, weight="bold", family="sans-serif")
            self.y += 12 * 1.5 / 72

    def close(self):
        if self.fig is not None:
            self.pdf.savefig(self.fig)
            self.plt.close(self.fig)
            self.fig = None

    # drawing, in inches from the top left
    def text(self, x, y, s, pt, **kw):
        self.fig.text(x / self.size[0], 1 - y / self.size[1], s, fontsize=pt, va="top", **kw)

    def line(self, x0, y0, x1, y1, color="0.6", lw=0.5):
        from matplotlib.lines import Line2D

        W, H = self.size
        self.fig.add_artist(Line2D([x0 / W, x1 / W], [1 - y0 / H, 1 - y1 / H], color=color, lw=lw))

    def rect(self, x, y, w, h, color):
        from matplotlib.patches import Rectangle

        W, H = self.size
        self.fig.add_artist(Rectangle((x / W, 1 - (y + h) / H), w / W, h / H, color=color, lw=0))

    # blocks
    def wrap(self, s, pt, family="serif"):
        chars = max(20, int(self.width / (EM[family] * pt / 72)))
        return textwrap.wrap(s, chars) or [""]

    def paragraph(self, s, pt=TEXT_PT, family="serif", weight="normal", keep=0.0):
        lines = self.wrap(s, pt, family)
        lh = pt * 1.35 / 72
        self.need(min(len(lines), 3) * lh + keep)
        for ln in lines:
            self.need(lh)
            self.text(MARGIN, self.y, ln, pt, family=family, weight=weight)
            self.y += lh
        self.y += lh * 0.5

    def pre(self, s):
        lh = PRE_PT * 1.3 / 72
        chars = max(20, int(self.width / (EM["mono"] * PRE_PT / 72)))
        for raw in s.splitlines():
            for ln in textwrap.wrap(raw, chars, subsequent_indent="    ", drop_whitespace=False) or [""]:
                self.need(lh)
                self.text(MARGIN, self.y, ln, PRE_PT, family="monospace")
                self.y += lh
        self.y += lh

    def heading(self, s):
        if self.pending:  # a section with no blocks: its heading alone
            self.need(0.0)
        self.pending = s

    def table(self, df, cap):
        df = shown(df)
        head = [str(c) for c in df.columns]
        body = cells_text(df)
        num = [numeric(df[c]) for c in df.columns]
        # the page it is on when it fits there (a landscape page holds a portrait table: no page
        # break for the orientation's sake), else portrait, landscape, smaller type last
        here = [(self.size, TABLE_PT), (self.size, 6.0)] if self.fig is not None else []
        for size, pt in here + [(PORTRAIT, TABLE_PT), (PORTRAIT, 6.0), (LANDSCAPE, TABLE_PT), (LANDSCAPE, 6.0),
                                (LANDSCAPE, MIN_TABLE_PT)]:
            cw = EM["sans"] * pt / 72
            widths = [self._col_chars(h, [r[i] for r in body]) for i, h in enumerate(head)]
            total = sum(w * cw + 0.1 for w in widths)
            if total <= size[0] - 2 * MARGIN:
                break
        groups = self._column_groups(widths, cw, size[0] - 2 * MARGIN)
        for gi, cols in enumerate(groups):
            part = f" (columns {gi + 1} of {len(groups)})" if len(groups) > 1 else ""
            self._table_part(cap + part, [head[i] for i in cols], [[r[i] for i in cols] for r in body],
                             [num[i] for i in cols], [widths[i] for i in cols], size, pt)

    @staticmethod
    def _col_chars(h, vals):
        words = max((len(w) for w in h.split()), default=1)
        return max([words, min(len(h), 14)] + [len(v) for v in vals])

    @staticmethod
    def _column_groups(widths, cw, room):
        """Columns split into pages' widths where even landscape cannot hold them; the first
        (the row's name) repeated in each."""
        groups, cur, used = [], [0], widths[0] * cw + 0.1
        for i in range(1, len(widths)):
            w = widths[i] * cw + 0.1
            if used + w > room and len(cur) > 1:
                groups.append(cur)
                cur, used = [0], widths[0] * cw + 0.1
            cur.append(i)
            used += w
        groups.append(cur)
        return groups

    def _table_part(self, cap, head, body, num, widths, size, pt):
        cw = EM["sans"] * pt / 72
        colw = [w * cw + 0.1 for w in widths]
        hl = [textwrap.wrap(h, max(1, w), break_on_hyphens=False) or [""] for h, w in zip(head, widths)]
        rh = pt * 1.45 / 72
        head_h = max(len(x) for x in hl) * rh + 0.04
        first = True
        rows = list(body)
        while first or rows:
            self.need(0.25 + head_h + rh * min(3, max(1, len(rows))), size)
            self.text(MARGIN, self.y, cap + ("" if first else " (continued)"), 8, weight="bold", family="sans-serif")
            self.y += 8 * 1.5 / 72
            top = self.y
            x = MARGIN
            self.rect(MARGIN, top, sum(colw), head_h, "0.90")
            for lines, w, isnum in zip(hl, colw, num):
                for k, ln in enumerate(lines):
                    self.text(x + (w - 0.05 if isnum else 0.05), top + 0.02 + k * rh, ln, pt, weight="bold",
                              family="sans-serif", ha="right" if isnum else "left")
                x += w
            self.y = top + head_h
            fit = max(1, int((self.left() - 0.05) // rh))
            chunk, rows = rows[:fit], rows[fit:]
            for r in chunk:
                x = MARGIN
                for v, w, isnum in zip(r, colw, num):
                    self.text(x + (w - 0.05 if isnum else 0.05), self.y + 0.02, v, pt, family="sans-serif",
                              ha="right" if isnum else "left")
                    x += w
                self.y += rh
                self.line(MARGIN, self.y, MARGIN + sum(colw), self.y, color="0.85", lw=0.3)
            bottom = self.y
            self.line(MARGIN, top, MARGIN + sum(colw), top, color="0.3", lw=0.7)
            self.line(MARGIN, top + head_h, MARGIN + sum(colw), top + head_h, color="0.3", lw=0.7)
            self.line(MARGIN, bottom, MARGIN + sum(colw), bottom, color="0.3", lw=0.7)
            x = MARGIN
            for w in [0] + colw:  # column rules
                x += w
                self.line(x, top, x, bottom, color="0.6", lw=0.4)
            self.y = bottom + 0.18
            first = False

    def figure(self, path, cap):
        from PIL import Image

        im = Image.open(path)
        w = self.width
        h = w * im.height / im.width
        cap_lines = self.wrap(cap, 8, "serif")
        ch = len(cap_lines) * 8 * 1.35 / 72 + 0.1
        room = self.size[1] - 2 * MARGIN - ch
        if h > room:  # a tall figure: scaled to the page's height
            w, h = w * room / h, room
        if self.left() < h + ch and self.left() > 0.45 * (self.size[1] - 2 * MARGIN):
            # the rest of this page holds it smaller rather than leaving the page half empty
            scale = (self.left() - ch) / h
            if scale >= 0.7:
                w, h = w * scale, h * scale
        self.need(h + ch)
        W, H = self.size
        ax = self.fig.add_axes([MARGIN / W, 1 - (self.y + h) / H, w / W, h / H])
        ax.imshow(im)
        ax.axis("off")
        self.y += h + 0.05
        for ln in cap_lines:
            self.text(MARGIN, self.y, ln, 8, family="serif", style="italic")
            self.y += 8 * 1.35 / 72
        self.y += 0.15


def render_pdf(path: Path, title: str, subtitle: str, secs: list[Section]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.backends.backend_pdf import PdfPages

    buf = io.BytesIO()
    with matplotlib.rc_context({"pdf.fonttype": 42}):  # TrueType: text stays extractable
        with PdfPages(buf, metadata={"Title": title, "Creator": f"rtbench {__version__}"}) as pdf:
            flow = _Flow(pdf, plt)
            flow.page(PORTRAIT)
            flow.text(MARGIN, flow.y, title, 16, weight="bold", family="sans-serif")
            flow.y += 16 * 1.6 / 72
            flow.paragraph(subtitle, pt=8, family="sans")
            for s in secs:
                flow.heading(s.title)
                for b in s.blocks:
                    if b[0] == "p":
                        flow.paragraph(b[1])
                    elif b[0] == "pre":
                        flow.pre(b[1])
                    elif b[0] == "table":
                        flow.table(b[2], b[3])
                    elif b[0] == "figure":
                        flow.figure(b[2], b[3])
            if flow.pending:
                flow.need(0.0)
            flow.close()
    results.atomic_write(path, buf.getvalue())


# ---------------------------------------------------------------- the verb

def _commits(run: Path, meta: dict) -> str:
    commits = results.cell_commits(run, meta)
    first = str((meta.get("git") or {}).get("commit"))[:10]
    if len(commits) <= 1:
        return first
    return f"{', '.join(c[:10] for c in commits)} (mixed: a run resumed under other code)"


def write_report(run, out_dir="runs", html=True, pdf=True) -> list[Path]:
    run = Path(run)
    meta = results.load_run(run)
    if not results.has_cells(run) and not (run / "samples.csv").is_file():
        raise RtbenchError(f"{run}: no cells/ and no samples.csv: not a finished run folder")
    results.require_cells(run)  # as compare-runs: a run with no finished cell is refused, not reported empty
    out_dir = _writable_folder(Path(out_dir))  # refused before the tables are made
    name = run.resolve().name
    with _work_folder(run) as work:
        tables, figures = outputs.make(work)  # from the cells, so a report always matches them
        title = f"rtbench: {name}"
        status = results.run_status(work, meta)
        subtitle = (f"{meta.get('machine', {}).get('label', '?')} | {meta.get('start')} .. {meta.get('end')} | "
                    f"git {_commits(work, meta)} | {meta.get('command', '')}" + (f" | {status}" if status else ""))
        secs = build_sections(work, meta, tables, figures)
        written = []
        if html:
            written.append(results.atomic_write(out_dir / f"{name}.html", render_html(title, subtitle, work, secs)))
        if pdf:
            render_pdf(out_dir / f"{name}.pdf", title, subtitle, secs)
            written.append(out_dir / f"{name}.pdf")
    return written


def _writable_folder(d: Path) -> Path:
    """--out-dir made if missing and checked writable: one line, not a traceback (issue 14.12)."""
    try:
        d.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise RtbenchError(f"{d}: is a file, not a folder (--out-dir)") from None
    except OSError as e:
        raise RtbenchError(f"{d}: cannot create the report folder ({e.strerror})") from None
    if not os.access(d, os.W_OK | os.X_OK):
        raise RtbenchError(f"{d}: the report folder is not writable (--out-dir)")
    return d


@contextmanager
def _work_folder(run: Path):
    """The run folder itself, where its tables and figures can be (re)written; else (a read-only
    folder, someone else's results) a temporary copy of it, so the report still goes to --out-dir."""
    targets = [run, run / "figures"]
    if all(os.access(t, os.W_OK | os.X_OK) for t in targets if t.exists()):
        yield run
        return
    with tempfile.TemporaryDirectory(prefix="rtbench-report-") as tmp:
        work = Path(tmp) / run.resolve().name
        try:
            shutil.copytree(run, work, ignore=shutil.ignore_patterns(".lock", "*.tmp"))
        except (OSError, shutil.Error) as e:
            raise RtbenchError(f"{run}: read-only, and cannot be copied to report from ({e})") from None
        for p in [work, *work.rglob("*")]:  # the copy keeps the read-only modes: make it ours
            try:
                p.chmod(p.stat().st_mode | 0o700 if p.is_dir() else p.stat().st_mode | 0o600)
            except OSError:
                pass
        yield work
