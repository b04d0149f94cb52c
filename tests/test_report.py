"""The report: one self-contained HTML with every table and figure, a PDF whose text holds the tables."""

from __future__ import annotations

import re

import pandas as pd
import pytest

from rtbench import report
from rtbench.cli import main
from rtbench.core.errors import RtbenchError

from test_outputs import mini_run

pypdf = pytest.importorskip("pypdf")


@pytest.fixture(scope="module")
def made(tmp_path_factory, models_dir):
    tmp = tmp_path_factory.mktemp("report")
    run = mini_run(tmp, models_dir)
    # The profile hook: any profile/*.csv becomes a table, any profile/*.png a figure.
    (run / "profile").mkdir()
    pd.DataFrame({"kernel": ["render"], "dram_gb_s": [123.4]}).to_csv(run / "profile" / "kernels.csv", index=False)
    (run / "profile" / "heat.png").write_bytes((run / "figures" / "fig_5_4.png").read_bytes())
    # A table of an experiment added later (peers.csv, ...) is shown too.
    pd.DataFrame({"backend": ["numba"], "fps": [1.5]}).to_csv(run / "peers.csv", index=False)
    out = tmp / "reports"
    assert main(["report", str(run), "--out-dir", str(out)]) == 0
    return run, out / "mini.html", out / "mini.pdf"


def tables_of(run):
    return sorted(p.stem for p in run.glob("*.csv") if p.stem not in ("samples", "summary"))


def test_html_holds_every_table_and_figure_inline(made):
    run, html, _ = made
    text = html.read_text()
    tables = tables_of(run)
    assert {"table_a1_numba", "table_a2_embree", "table_5_1_numba", "flop_budget", "regression"} <= set(tables)
    for t in tables:
        assert f'id="table-{t}"' in text, t
    for f in (run / "figures").glob("*.png"):
        assert f'id="fig-{f.stem}"' in text, f.stem
    assert 'id="table-peers"' in text and 'id="table-profile_kernels"' in text and 'id="fig-profile_heat"' in text
    # Self-contained: images inline, nothing fetched.
    assert text.count("data:image/png;base64,") >= len(list((run / "figures").glob("*.png")))
    assert not re.search(r'(src|href)="(https?:|//|file:)', text)
    for head in ("Table A.1", "Table A.2", "Table 5.1", "Figure 5.1", "Figure 5.4", "FLOP budget",
                 "Block size", "Embree regression", "Machine and software", "thesis"):
        assert head in text, head


def test_pdf_text_holds_the_tables(made):
    run, _, pdf = made
    text = "\n".join(p.extract_text() for p in pypdf.PdfReader(pdf).pages)
    for cap in ("Table A.1 (numba)", "Table A.2 (embree)", "Table 5.1 (numba)", "FLOP budget", "Profile: kernels"):
        assert cap in text, cap
    a2 = pd.read_csv(run / "table_a2_numba.csv", index_col=0)
    for v in a2["cow_fps"]:
        assert report._fmt(float(v)) in text  # the table's figures, as text
    assert "thesis" in text and "speed-up" in text


def test_only_html_or_pdf_and_bad_folder(made, tmp_path, capsys):
    run, _, _ = made
    assert main(["report", str(run), "--html", "--out-dir", str(tmp_path)]) == 0
    assert [p.name for p in tmp_path.iterdir()] == ["mini.html"]
    with pytest.raises(RtbenchError, match="no such run folder"):
        report.write_report(tmp_path / "nope", tmp_path)
    assert main(["report", str(tmp_path / "nope")]) == 2
    assert "no such run folder" in capsys.readouterr().err
