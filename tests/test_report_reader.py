"""The report for a reader (issue 15.5): a headline first, bands in figures with repeats, HTML
tables that fit and show no row numbers, PDF tables laid out as tables, and no title, caption,
sentence or figure text that names a scene, size or resolution the run lacks."""

from __future__ import annotations

import io
import re

import matplotlib.text
import pandas as pd
import pytest

from rtbench import outputs, plots, report, results, runner

pypdf = pytest.importorskip("pypdf")

# A run shaped like a quick one at toy sizes, with rounds; the sphere left out of a2-objects and
# no 1024x768 anywhere, so that text copied from a full run would name what this one lacks.
TOY = {
    "a1-planes": 'kind = "fps"\nscenes = ["plane:8", "plane:128", "plane:8192"]\nresolutions = ["32x24", "48x32"]\nrepeats = 3\n',
    "a2-objects": 'kind = "fps"\nscenes = ["cow"]\nresolutions = ["32x24", "64x48"]\nrenders = ["32x24", "64x48"]\n'
                  'repeats = 3\n',
    "scaling": 'kind = "peers"\nscenes = ["plane:8", "plane:512", "cow"]\nresolutions = ["40x30"]\nrepeats = 3\n',
    "refine": 'kind = "refine"\nscenes = ["cow", "teapot"]\nresolutions = ["48x36"]\nrepeats = 1\n',
    "toy": 'include = ["a1-planes", "a2-objects", "scaling", "refine"]\n',
}
KNOWN_SCENES = ("sphere", "cow", "teapot", "homer", "spot", "stanford-bunny", "bunny", "plane")


@pytest.fixture(scope="module")
def toy(tmp_path_factory, models_dir):
    tmp = tmp_path_factory.mktemp("reader")
    for name, text in TOY.items():
        (tmp / f"{name}.toml").write_text(text)
    out = tmp / "toy"
    runner.run([str(tmp / "toy.toml")], out, backends="numba,embree", models_dir=models_dir, rounds=2,
               argv=["rtbench", "run", "toy"], stream=io.StringIO())
    texts = {}
    real = plots.save

    def save(fig, path):  # every text a figure draws
        texts[path.stem] = [t.get_text() for t in fig.findobj(matplotlib.text.Text) if t.get_text().strip()]
        return real(fig, path)

    plots.save = save
    try:
        meta = results.load_run(out)
        tables, figures = outputs.make(out)
        secs = report.build_sections(out, meta, tables, figures)
        written = report.write_report(out, tmp / "reports")
    finally:
        plots.save = real
    return out, secs, texts, written


def facts(run):
    """The resolutions, scenes and triangle counts of every table the run's cells wrote."""
    r = results.Run(run)
    res, scenes, tris = set(), set(), set()
    for df in [r.samples, *r.frames.values()]:
        if {"width", "height", "scene"} <= set(df.columns):
            res |= {f"{int(w)}x{int(h)}" for w, h in zip(df.width, df.height)}
            scenes |= set(df.scene)
        if "triangles" in df.columns:
            tris |= {int(t) for t in df.triangles.dropna()}
    return res, scenes, tris


def offending(text, res, scenes, tris):
    """What a piece of text names that the run lacks (text about the thesis may name the thesis's)."""
    if "thesis" in text.lower():
        return []
    bad = [r for r in re.findall(r"\b\d{2,5}x\d{2,5}\b", text) if r not in res]
    bad += [n for n in re.findall(r"(\d[\d,]*) triangles", text) if int(n.replace(",", "")) not in tris]
    bad += [f"plane:{n}" for n in re.findall(r"plane:(\d+)", text) if f"plane:{n}" not in scenes]
    words = set(re.findall(r"[a-z][a-z-]+", text.lower()))
    bad += [sc for sc in KNOWN_SCENES if sc in words and sc != "plane" and not any(x.startswith(sc) for x in scenes)]
    return bad


def test_no_text_names_what_the_run_lacks(toy):
    run, secs, texts, _ = toy
    res, scenes, tris = facts(run)
    assert "1024x768" not in res and "sphere" not in scenes
    pieces = []
    for s in secs:
        if s.anchor == "machine":
            continue  # the machine's JSON and state table, verbatim
        pieces.append(("title", s.title))
        for b in s.blocks:
            if b[0] == "p":
                pieces.append((s.anchor, b[1]))
            elif b[0] in ("table", "figure"):
                pieces.append((f"{s.anchor} caption", b[3]))
    for fig, ts in texts.items():
        pieces += [(fig, t) for t in ts]
    bad = [(where, t, offending(t, res, scenes, tris)) for where, t in pieces if offending(t, res, scenes, tris)]
    assert not bad, "\n".join(f"{w}: {o} in {t!r}" for w, t, o in bad)
    # the quick run's old faults, by name: scaling as measured, refine a line per frame
    scaling = " ".join(texts["fig_scaling"])
    assert "continued to 5,804 triangles" in scaling and "40x30" in scaling and "8,388,608" not in scaling
    assert sum("cow 48x36" in t for t in texts["fig_refine"]) >= 2 and sum("teapot 48x36" in t for t in texts["fig_refine"]) >= 2


def test_headline_comes_first_and_is_the_runs(toy):
    run, secs, _, (html, pdf) = toy
    assert secs[0].anchor == "headline" and secs[1].anchor == "about"
    head = secs[0]
    text = " ".join(b[1] for b in head.blocks if b[0] == "p")
    assert "the cow at 1024x768 (2.11 FPS" in text and "this run has the cow only up to 64x48" in text
    assert "largest scene, plane:8192 (8,192 triangles) at 48x32" in text
    assert "no GPU backend ran" in text
    t = [b for b in head.blocks if b[0] == "table"][0][2]
    assert set(t.backend) == {"numba", "embree"} and "cow 64x48 FPS" in t.columns and "cow 64x48 IQR" in t.columns
    page = html.read_text()
    assert page.index('id="headline"') < page.index('id="about"')


def test_figures_with_repeats_have_bands(toy):
    _, _, texts, _ = toy
    for fig in ("fig_5_1_numba", "fig_5_4"):
        assert any("IQR of 6 frames over 2 rounds" in t for t in texts[fig]), texts[fig]
    assert any("bands" in t for t in texts["fig_scaling"])
    assert any("median of 2 rounds, band" in t for t in texts["fig_refine"])


def test_html_tables_fit_left_aligned_no_index(toy):
    _, _, _, (html, _) = toy
    page = html.read_text()
    assert page.count('<div class="table-wrap">') == page.count("<table ")
    assert ".table-wrap { max-width: 100%; overflow-x: auto" in page
    assert '<th class="text">backend</th>' in page and '<td class="text">numba</td>' in page
    assert '<td class="num">' in page
    assert "<th></th>" not in page and '<th class="num"></th>' not in page  # no unnamed index column
    assert '<th class="num">triangles</th>' in page  # a meaningful index is a column


def test_pdf_tables_are_tables_and_pages_are_full(toy, tmp_path):
    _, _, _, (_, pdf) = toy
    reader = pypdf.PdfReader(pdf)
    pages = [p.extract_text() for p in reader.pages]
    for i, p in enumerate(reader.pages[:-1]):  # no near-empty pages: text or a figure on each
        assert bool(p.images) or len(pages[i]) > 400, (i, pages[i][:200])
    # a long table: its header again on every page it spans; a wide one: a landscape page, and
    # where even that is too narrow, column groups that each repeat the first column
    from rtbench.section import Section

    long = pd.DataFrame({"backend": ["numba"] * 150, "scene": [f"plane:{2 ** (i % 20)}" for i in range(150)],
                         "fps": [float(i) + 0.5 for i in range(150)]})
    wide = pd.DataFrame({"name": ["a", "b"], **{f"measure_{i:02d}_long_name": [1.25 * i, 2.5 * i] for i in range(40)}})
    sec = Section("T", "t")
    sec.p("A paragraph.")
    sec.table("long", long, "Long table")
    sec.table("wide", wide, "Wide table")
    out = tmp_path / "t.pdf"
    report.render_pdf(out, "title", "subtitle", [sec])
    r = pypdf.PdfReader(out)
    texts = [p.extract_text() for p in r.pages]
    cont = [t for t in texts if "Long table (continued)" in t]
    assert cont and all("backend" in t and "scene" in t and "fps" in t for t in cont)
    assert sum(t.count("149.5") for t in texts) == 1 and "0.5" in texts[0]
    sizes = [(round(float(p.mediabox.width)), round(float(p.mediabox.height))) for p in r.pages]
    assert sizes[0] == (595, 842) and (842, 595) in sizes  # portrait; landscape for the wide table
    groups = [t for t in texts if "Wide table (columns" in t]
    assert groups and all("name" in t for t in groups)


def test_report_names_cells_measured_while_throttled(toy, tmp_path):
    import json
    import shutil

    run = tmp_path / "run"
    shutil.copytree(toy[0], run)
    f = sorted((run / "cells").glob("a2-objects__numba__cow*.json"))[0]
    rec = json.loads(f.read_text(encoding="utf-8"))
    gpu = {"sm_mhz": 1410.0, "sm_max_mhz": 1980.0, "mem_mhz": 2619.0, "temperature_c": 84.0, "power_w": 699.0,
           "throttle_reasons": ["sw_power_cap", "sw_thermal_slowdown"]}
    rec["state"]["end"]["gpu"] = gpu
    f.write_text(json.dumps(rec), encoding="utf-8")
    lines = report.state_lines(run)
    text = " ".join(lines)
    c = rec["cell"]
    assert f"Throttled: 1 of" in text and f"{c['backend']} {c['scene']} {c['width']}x{c['height']}" in text
    assert "sw_power_cap,sw_thermal_slowdown" in text
    assert "SM clock 1410-1410 MHz (maximum 1980 MHz)" in text and "84-84 C" in text
    summary = report.state_summary(__import__("rtbench.results", fromlist=["x"]).state_table(run))
    assert int(summary.set_index("backend").loc["numba", "throttled cells"]) == 1
