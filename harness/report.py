"""`rtbench report results/NAME`: reports/NAME.html (one self-contained file, images inlined) and
reports/NAME.pdf (matplotlib PdfPages, tables as real text so pdftotext/pypdf read them).

Both are drawn from one list of sections (chapter 5, Appendix A, chapter 6, then ours), each a
list of blocks: paragraphs, tables (DataFrames) and figures (PNGs of the run folder). A
``profile/`` folder in the run (written by `rtbench profile`) adds a section: its CSVs as tables,
its PNGs as figures.
"""

from __future__ import annotations

import base64
import html
import io
import json
import textwrap
from dataclasses import dataclass, field
from pathlib import Path
from string import Template

import pandas as pd

from . import __version__, plots, results
from .core.errors import RtbenchError

TEMPLATE = Path(__file__).with_name("report_template.html")


@dataclass
class Section:
    title: str
    anchor: str
    blocks: list = field(default_factory=list)  # ("p", text) | ("table", name, df, caption) | ("figure", name, path, caption) | ("pre", text)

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


def _fmt(x):
    if isinstance(x, float):
        if x != x:
            return ""
        return f"{x:.4g}" if abs(x) < 1e6 else f"{x:.4e}"
    return x


def _read(run: Path, name: str) -> pd.DataFrame | None:
    p = run / name
    if not p.is_file():
        return None
    df = pd.read_csv(p)
    return df


def _indexed(df):
    return df.set_index(df.columns[0]) if df is not None and not df.empty else df


def build_sections(run: Path, meta: dict) -> list[Section]:
    figs = {p.stem: p for p in sorted((run / "figures").glob("*.png"))}
    backends = [b for b in meta.get("backends", [])]
    machine = meta.get("machine", {})
    secs = []

    s = Section("About this run", "about")
    s.p(f"Machine: {machine.get('label', '?')}. "
        + ("These are CPU results: no GPU was in use, so the speed-ups over the thesis's GTX 1060 "
           "compare a CPU of today with a GPU of 2016." if not machine.get("gpu") else
           f"GPU in use: {machine['gpu'].get('gpu')}."))
    s.p(f"Experiments: {', '.join(meta.get('experiments', []))}{' (quick variant)' if meta.get('quick') else ''}. "
        f"Backends: {', '.join(backends) or 'none'}. FPS = 1000 / median frame time; a frame's time starts "
        "with the camera's rays made and ends with its image (GPU backends: GPU time; CPU backends: wall "
        "time). The thesis's figures (GTX 1060, from its Appendix A and chapter 6) stand beside "
        "ours in every table (columns 'thesis', 'speed-up') and as dashed lines in every plot.")
    loads = [x for inv in meta.get("invocations", []) for x in (inv.get("load_start"), inv.get("load_end")) if x is not None]
    if loads and max(loads) > (machine.get("cores") or 1):
        s.p(f"The machine was busy with other work: 1-minute load average up to {max(loads):g} on "
            f"{machine.get('cores')} cores; CPU timings are noisier and slower than on an idle machine.")
    for n, why in meta.get("skipped_backends", {}).items():
        s.p(f"Skipped backend {n}: {why}.")
    for n in meta.get("notes", []):
        s.p(f"Note: {n}.")
    for f in meta.get("failures", []):
        s.p(f"Failed cell {f['cell']}: {f['error']}")
    secs.append(s)

    s = Section("5.1 Planes: Table A.1 and Figure 5.1", "planes")
    for b in backends:
        s.table(f"table_a1_{b}", _indexed(_read(run, f"table_a1_{b}.csv")),
                f"Table A.1 ({b}): median FPS of a plane of N triangles (rows) at five resolutions, beside the thesis")
        s.figure(f"fig_5_1_{b}", figs.get(f"fig_5_1_{b}"), f"Figure 5.1 ({b}): triangles against FPS; thesis dashed")
    s.table("table_rays_a1", _read(run, "table_rays_a1.csv"),
            "Planes, every cell: median frame time, spread (IQR as % of the median), FPS and million rays/s")
    secs.append(s)

    s = Section("5.2 Objects: Table A.2, Table 5.1, Figures 5.2 to 5.4", "objects")
    for b in backends:
        s.table(f"table_a2_{b}", _indexed(_read(run, f"table_a2_{b}.csv")),
                f"Table A.2 ({b}): median FPS of the sphere (720 triangles) and the cow (5804), beside the thesis")
    for b in backends:
        s.table(f"table_5_1_{b}", _indexed(_read(run, f"table_5_1_{b}.csv")),
                f"Table 5.1 ({b}): FPS and whether the interactive camera is usable (FPS >= {results.USABLE_FPS:g})")
    s.table("table_rays_a2", _read(run, "table_rays_a2.csv"),
            "Objects, every cell: median frame time, spread (IQR as % of the median), FPS and million rays/s")
    s.figure("fig_5_4", figs.get("fig_5_4"), "Figure 5.4: pixels against FPS for the sphere and the cow; thesis dashed")
    s.figure("fig_5_2", figs.get("fig_5_2"), "Figure 5.2: the sphere at 320x240, 640x480 and 1024x768")
    s.figure("fig_5_3", figs.get("fig_5_3"), "Figure 5.3: the cow at 320x240, 640x480 and 1024x768")
    s.p("The thesis's own renders (its Figures 5.2 and 5.3) are images of its PDF that the text we have "
        "does not hold; its measured figures, which it does hold, are in the tables and plots above.")
    secs.append(s)

    s = Section("6 The FLOP budget", "flops")
    from . import flops

    s.p(f"Brute force at 1920x1080 with the cow: pixels x triangles primary tests plus hits x triangles shadow "
        f"tests. The thesis counted {flops.THESIS_TESTS:,} tests at {flops.THESIS_FLOPS_PER_TEST} FLOPs against "
        f"the GTX 1060's {flops.THESIS_PEAK_GFLOPS:,.0f} GFLOP/s: {flops.THESIS_FPS_BOUND} FPS at best. Our camera "
        f"gives our own hit count. With the BVH the bound comes from the measured counters at "
        f"{flops.SLAB_FLOPS} FLOPs a box test and {flops.MT_FLOPS} a triangle test (counted from the code).")
    fb = _read(run, "flop_budget.csv")
    s.table("flop_budget", fb, "FLOP budget: FPS bounds from peak FP32, and measured FPS as a fraction of the BVH bound")
    s.figure("fig_flop_budget", figs.get("fig_flop_budget"), "FLOP budget (log scale)")
    if fb is None:
        s.p("Not measured in this run (experiment flop-budget).")
    secs.append(s)

    s = Section("3.3.2 Block size", "block")
    bs = _read(run, "table_block_size.csv")
    s.table("table_block_size", bs, "Block shapes: cuda-thesis on the cow at 1024x768 (the thesis found 16x16x1 best)")
    s.figure("fig_block_size", figs.get("fig_block_size"), "Frame time per block shape")
    if bs is None:
        s.p("Not measured: " + "; ".join(n for n in meta.get("notes", []) if n.startswith("block-size"))
            if any(n.startswith("block-size") for n in meta.get("notes", [])) else "Not measured in this run.")
    secs.append(s)

    s = Section("Embree regression", "regression")
    reg = _read(run, "regression.csv")
    if reg is not None and not reg.empty:
        bad = reg[~reg.passed.astype(bool)]
        s.p(f"{len(reg)} comparisons with Embree, {len(bad)} below the thresholds "
            f"(hit agreement, t error p99, shadow agreement, image PSNR)." + (" FAILED." if len(bad) else " All passed."))
        cols = [c for c in ("backend", "scene", "triangles", "width", "height", "hit_agreement", "triangle_agreement",
                            "t_rel_err_p99", "shadow_agreement", "image_psnr_db", "image_identical", "speed_ratio", "passed", "failures")
                if c in reg.columns]
        s.table("regression", reg[cols], "Every backend against Embree: agreement, and primary-ray speed ratio (backend / Embree)")
        if "edge_leaks" in reg.columns:
            lk = (reg.dropna(subset=["edge_leaks"]).drop_duplicates(["backend", "scene"])
                  [["backend", "scene", "edge_rays", "edge_leaks", "ref_edge_leaks"]])
            s.p("Watertightness: rays aimed exactly at shared edges and vertices (harness/numerics.py) that "
                "got through the surface, per backend, beside Embree's own (ref_edge_leaks). rtbench's "
                "own tracers (numba, cuda) must show 0; the peers' counts are measured, not fixed.")
            s.table("leaks", lk, "Edge and vertex rays that leaked, per backend and scene")
    else:
        s.p("Not measured in this run (experiment embree-regression).")
    secs.append(s)

    if figs.get("fig_refine"):
        s = Section("6 Outlook: coarse to fine", "refine")
        s.p("The thesis's last idea: render every STEP-th pixel first, then trace only the cells whose "
            "corners disagree (harness/refine.py). Rays, time and PSNR against the same backend's full "
            "frame: a backend with its own coarse to fine (cuda's kernels, numba's parallel loop) on its "
            "frame time (GPU time, kernel time), any other through the host pipeline on wall time. "
            "work_fraction, where the backend counts its traversal, is the traced pixels' share of the "
            "full frame's work: 1 / it bounds the speed-up. The table (refine.csv) is under More tables.")
        s.figure("fig_refine", figs.get("fig_refine"), "Coarse to fine: PSNR against rays traced; speed-up per step")
        secs.append(s)

    if figs.get("fig_peers") or figs.get("fig_scaling"):
        s = Section("Past the thesis: GPU peers and scaling", "peers")
        s.p("Every GPU backend on the same frames and the same rays (peers.csv), and build time, frame "
            "time and memory from 8 to 8,388,608 triangles (scaling.csv); the tables are under More tables.")
        s.figure("fig_peers", figs.get("fig_peers"), "Peers: full-frame FPS per frame and backend (log scale)")
        s.figure("fig_scaling", figs.get("fig_scaling"), "Scaling: build, frame and memory against triangles (log-log)")
        secs.append(s)

    shown = {b[1] for sec in secs for b in sec.blocks if b[0] == "table"}
    more = [p for p in sorted(run.glob("*.csv")) if p.stem not in shown | {"samples", "summary"}]
    if more:  # tables of experiments added later (peers, scaling, ...)
        s = Section("More tables", "more")
        for p in more:
            s.table(p.stem, pd.read_csv(p), f"{p.stem} ({p.name})")
        secs.append(s)

    prof = run / "profile"
    if prof.is_dir():
        s = Section("Profile", "profile")
        for p in sorted(prof.glob("*.csv")):
            s.table(f"profile_{p.stem}", pd.read_csv(p), f"Profile: {p.stem}")
        for p in sorted(prof.glob("*.png")):
            s.figure(f"profile_{p.stem}", p, f"Profile: {p.stem}")
        secs.append(s)

    s = Section("Machine and software", "machine")
    keep = {k: meta.get(k) for k in ("machine", "backend_info", "versions", "git", "command", "invocations", "start", "end",
                                     "schema_version", "quick", "repeats_override")}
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

def write_report(run, out_dir="reports", html=True, pdf=True) -> list[Path]:
    run = Path(run)
    meta = results.load_run(run)
    if (run / "cells").is_dir():
        results.write_tables(run)  # from the cells, so a report always matches them
    elif not (run / "samples.csv").is_file():
        raise RtbenchError(f"{run}: no cells/ and no samples.csv: not a finished run folder")
    plots.write_all(run)
    name = run.resolve().name
    title = f"rtbench: {name}"
    subtitle = (f"{meta.get('machine', {}).get('label', '?')} | {meta.get('start')} .. {meta.get('end')} | "
                f"git {str((meta.get('git') or {}).get('commit'))[:10]} | {meta.get('command', '')}")
    secs = build_sections(run, meta)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    if html:
        written.append(results.atomic_write(out_dir / f"{name}.html", render_html(title, subtitle, run, secs)))
    if pdf:
        render_pdf(out_dir / f"{name}.pdf", title, subtitle, secs)
        written.append(out_dir / f"{name}.pdf")
    return written
