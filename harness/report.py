"""`rtbench report results/NAME`: reports/NAME.html (one self-contained file, images inlined) and
reports/NAME.pdf (matplotlib PdfPages, tables as real text so pdftotext/pypdf read them).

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
    if isinstance(x, float):
        if x != x:
            return ""
        return f"{x:.4g}" if abs(x) < 1e6 else f"{x:.4e}"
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
    for n, why in meta.get("skipped_backends", {}).items():
        s.p(f"Skipped backend {n}: {why}.")
    for n in notes:
        s.p(f"Note: {n}.")
    for f in meta.get("failures", []):
        s.p(f"Failed cell {f['cell']}: {f['error']}")
    return s


def build_sections(run: Path, meta: dict, tables: dict | None = None, figures: dict | None = None) -> list[Section]:
    """About, every kind's sections, More tables, Machine and software. ``tables`` and ``figures``
    as rtbench.outputs.make returns them (made here when not given)."""
    if tables is None or figures is None:
        tables, figures = outputs.make(run)
    data = results.Run(run)
    secs, appendix = [about(run, meta)], []
    for k in kinds.every():
        for sec in k.sections(data, tables, figures):
            (appendix if sec.appendix else secs).append(sec)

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
    s.pre(json.dumps(keep, indent=2, default=str))
    secs.append(s)
    return secs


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
                t = df.to_html(na_rep="", float_format=lambda x: str(_fmt(x)), border=0, escape=True)
                t = t.replace("<table", f'<table id="table-{name}"', 1)
                t = t.replace(">", f"><caption>{html.escape(cap)}</caption>", 1)
                body.append(t)
            elif b[0] == "figure":
                _, name, path, cap = b
                body.append(f'<figure id="fig-{name}"><img alt="{html.escape(cap)}" '
                            f'src="data:image/png;base64,{_b64(path)}"><figcaption>{html.escape(cap)}</figcaption></figure>')
    from .results import now

    return Template(TEMPLATE.read_text(encoding="utf-8")).substitute(
        title=html.escape(title), subtitle=html.escape(subtitle), toc="\n".join(toc), body="\n".join(body),
        version=__version__, run=html.escape(str(run)), generated=now())


# ---------------------------------------------------------------- PDF

A4_LANDSCAPE = (11.69, 8.27)
LINES_PER_PAGE = 62
LINE_WIDTH = 190  # monospace characters across a landscape page at 6.5 pt


def _text_lines(s: Section) -> list[tuple[str, str]]:
    """(style, line) for every line of a section's text and tables; figures come separately."""
    out = [("h", s.title), ("", "")]
    for b in s.blocks:
        if b[0] == "p":
            out += [("", ln) for ln in textwrap.wrap(b[1], LINE_WIDTH - 10)] + [("", "")]
        elif b[0] == "pre":
            out += [("", ln[:LINE_WIDTH]) for ln in b[1].splitlines()] + [("", "")]
        elif b[0] == "table":
            _, name, df, cap = b
            txt = df.to_string(na_rep="", float_format=lambda x: str(_fmt(x)), line_width=LINE_WIDTH)
            out += [("b", cap)] + [("", ln[:LINE_WIDTH]) for ln in txt.splitlines()] + [("", "")]
    return out


def render_pdf(path: Path, title: str, subtitle: str, secs: list[Section]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.backends.backend_pdf import PdfPages
    from PIL import Image

    buf = io.BytesIO()
    with matplotlib.rc_context({"pdf.fonttype": 42}):  # TrueType: text stays extractable
        with PdfPages(buf, metadata={"Title": title, "Creator": f"rtbench {__version__}"}) as pdf:
            def page(lines, head=None):
                fig = plt.figure(figsize=A4_LANDSCAPE)
                y = 0.96
                if head:
                    fig.text(0.04, y, head[0], fontsize=14, weight="bold")
                    fig.text(0.04, y - 0.03, head[1], fontsize=8)
                    y -= 0.07
                for style, ln in lines:
                    if style == "h":
                        fig.text(0.04, y, ln, fontsize=11, weight="bold")
                    else:
                        fig.text(0.04, y, ln, fontsize=6.5, family="monospace", weight="bold" if style == "b" else "normal")
                    y -= 0.0145
                pdf.savefig(fig)
                plt.close(fig)

            first = True
            for s in secs:
                lines = _text_lines(s)
                for i in range(0, len(lines), LINES_PER_PAGE):
                    page(lines[i:i + LINES_PER_PAGE], (title, subtitle) if first else None)
                    first = False
                for b in s.blocks:
                    if b[0] == "figure":
                        _, name, p, cap = b
                        fig = plt.figure(figsize=A4_LANDSCAPE)
                        ax = fig.add_axes([0.03, 0.06, 0.94, 0.88])
                        ax.imshow(Image.open(p))
                        ax.axis("off")
                        fig.text(0.04, 0.02, cap, fontsize=9)
                        pdf.savefig(fig)
                        plt.close(fig)
    results.atomic_write(path, buf.getvalue())


# ---------------------------------------------------------------- the verb

def _commits(run: Path, meta: dict) -> str:
    commits = results.cell_commits(run, meta)
    first = str((meta.get("git") or {}).get("commit"))[:10]
    if len(commits) <= 1:
        return first
    return f"{', '.join(c[:10] for c in commits)} (mixed: a run resumed under other code)"


def write_report(run, out_dir="reports", html=True, pdf=True) -> list[Path]:
    run = Path(run)
    meta = results.load_run(run)
    if not (run / "cells").is_dir() and not (run / "samples.csv").is_file():
        raise RtbenchError(f"{run}: no cells/ and no samples.csv: not a finished run folder")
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
