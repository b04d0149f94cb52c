"""compare-runs: ratios, significance as asv/pyperf mark it, the exit code."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from rtbench import compare_runs as cr
from rtbench.cli import main
from rtbench.core.errors import RtbenchError


def test_mann_whitney_matches_known_values():
    # Reference values (scipy.stats.mannwhitneyu, exact, two-sided).
    assert cr.mann_whitney([1, 2, 3, 4, 5], [6, 7, 8, 9, 10]) == (0.0, pytest.approx(2 / 252))
    assert cr.mann_whitney([1, 3, 5, 7], [2, 4, 6, 8])[1] == pytest.approx(0.6857142857)
    assert cr.mann_whitney([1, 2, 3], [4, 5, 6])[1] == pytest.approx(0.1)
    rng = np.random.default_rng(1)
    assert cr.mann_whitney(rng.normal(0, 1, 40), rng.normal(2, 1, 40))[1] < 1e-6  # normal approximation
    assert cr.mann_whitney([1, 1, 2, 2], [1, 2, 1, 2])[1] > 0.5  # ties


def test_significance_falls_back_to_ranges_for_few_repeats():
    sig, p, how = cr.significance([1.0, 1.1], [2.0, 2.1])
    assert sig and "disjoint" in how
    sig, p, how = cr.significance([1.0, 2.5], [2.0, 3.0])
    assert not sig
    sig, p, how = cr.significance([1, 1.1, 1.2, 1.05, 1.15], [2, 2.1, 2.2, 2.05, 2.15])
    assert sig and how == "Mann-Whitney U"


def fake_run(path, cells):
    path.mkdir()
    (path / "metadata.json").write_text(json.dumps({"schema_version": 1}))
    rows = [{"experiment": "e", "backend": b, "scene": "cow", "triangles": 5804, "width": 64, "height": 48,
             "block": "", "repeat": i, "frame_ms": ms} for b, times in cells.items() for i, ms in enumerate(times)]
    pd.DataFrame(rows).to_csv(path / "samples.csv", index=False)
    return path


def test_slower_run_exits_non_zero(tmp_path, capsys):
    a = fake_run(tmp_path / "a", {"numba": [10, 10.2, 9.9, 10.1, 10.05], "embree": [5, 5.1, 4.9, 5.05, 4.95]})
    b = fake_run(tmp_path / "b", {"numba": [15, 15.2, 14.9, 15.1, 15.05], "embree": [5.02, 5.0, 4.97, 5.06, 4.99]})
    t, slower = cr.compare_runs(a, b)
    row = t.set_index("backend")
    assert row.loc["numba", "mark"] == "+" and row.loc["numba", "ratio"] == pytest.approx(15.05 / 10.05)
    assert row.loc["embree", "mark"] == "~"
    assert list(slower.backend) == ["numba"]
    assert main(["compare-runs", str(a), str(b), "--csv", str(tmp_path / "c.csv")]) == 1
    out = capsys.readouterr().out
    assert "1 cells of" in out and "+" in out and (tmp_path / "c.csv").is_file()
    # Faster is marked '-' and passes; a threshold above the slowdown passes too.
    assert main(["compare-runs", str(b), str(a)]) == 0
    assert " -" in capsys.readouterr().out
    assert main(["compare-runs", str(a), str(b), "--threshold", "1.6"]) == 0


def test_bad_inputs_are_one_line(tmp_path, capsys):
    a = fake_run(tmp_path / "a", {"numba": [1, 2]})
    b = tmp_path / "b"
    b.mkdir()
    (b / "samples.csv").write_text("experiment,backend,scene,width,height,block,repeat,frame_ms\nx,y,z,1,1,,0,1\n")
    with pytest.raises(RtbenchError, match="no cell in common"):
        cr.compare_runs(a, b)
    with pytest.raises(RtbenchError, match="threshold"):
        cr.compare_runs(a, a, threshold=0.9)
    assert main(["compare-runs", str(a), str(tmp_path / "nope")]) == 2
    assert "no samples.csv" in capsys.readouterr().err
