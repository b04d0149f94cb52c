"""Run folders: atomic files, metadata, summaries and the thesis-shaped tables."""

from __future__ import annotations

import os
import stat

import numpy as np
import pandas as pd
import pytest

from rtbench import results
from rtbench.core.errors import RtbenchError


def samples(rows):
    """Synthetic samples: (experiment, backend, scene, triangles, w, h, [frame ms ...])."""
    out = []
    for exp, b, scene, tri, w, h, times in rows:
        for i, ms in enumerate(times):
            out.append({"experiment": exp, "backend": b, "scene": scene, "triangles": tri, "width": w, "height": h,
                        "block": "", "repeat": i, "frame_ms": ms, "end_to_end_ms": ms, "rays": w * h,
                        "build_ms": 1.0, "nodes_visited": None, "tris_tested": None, "hits": 10})
    return pd.DataFrame(out)


def test_atomic_write_is_whole_or_nothing(tmp_path):
    p = results.atomic_write(tmp_path / "a" / "x.txt", "hello")
    assert p.read_text() == "hello"
    assert stat.S_IMODE(os.stat(p).st_mode) & 0o044  # readable by others, unlike mkstemp's 0600

    class Boom(str):
        def encode(self):
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        results.atomic_write(p, Boom("new"))
    assert p.read_text() == "hello" and [f.name for f in p.parent.iterdir()] == ["x.txt"]


def test_metadata_has_what_the_issue_asks(monkeypatch):
    m = results.new_metadata(["rtbench", "run", "all"], ["all"], ["numba"], {"optix": "no GPU"}, True, None)
    assert m["schema_version"] == results.SCHEMA_VERSION and m["start"] and m["end"] is None
    assert m["command"] == "rtbench run all" and m["skipped_backends"] == {"optix": "no GPU"}
    mach = m["machine"]
    assert mach["cpu"] and mach["cores"] >= 1 and "label" in mach
    if mach["gpu"] is None:
        assert mach["label"].startswith("CPU only")
    for pkg in ("numpy", "numba", "embreex"):
        assert m["versions"][pkg]
    assert "commit" in m["git"]


def test_summary_median_and_spread():
    df = samples([("a2-objects", "numba", "cow", 5804, 320, 240, [10.0, 20.0, 30.0, 40.0, 1000.0])])
    s = results.summarize(df)
    assert len(s) == 1
    r = s.iloc[0]
    assert r.n == 5 and r.frame_ms_median == 30.0 and r.fps == pytest.approx(1e3 / 30)
    assert r.frame_ms_q1 == 20.0 and r.frame_ms_q3 == 40.0 and r.frame_ms_max == 1000.0
    assert r.rays_per_s == pytest.approx(320 * 240 / 0.03)
    assert results.summarize(df.iloc[:0]).columns.tolist() == results.SUMMARY_COLUMNS


def test_load_run_errors_are_one_line(tmp_path):
    with pytest.raises(RtbenchError, match="no such run folder"):
        results.load_run(tmp_path / "nope")
    (tmp_path / "metadata.json").write_text("{bad")
    with pytest.raises(RtbenchError, match="not valid JSON"):
        results.load_run(tmp_path)
    (tmp_path / "metadata.json").write_text('{"schema_version": 99}')
    with pytest.raises(RtbenchError, match="schema 99"):
        results.load_run(tmp_path)
    with pytest.raises(RtbenchError, match="no samples.csv"):
        results.load_samples(tmp_path)
