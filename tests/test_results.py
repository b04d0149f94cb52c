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


def test_table_a1_is_the_thesis_shape_beside_the_thesis():
    rows = [("a1-planes", "numba", f"plane:{n}", n, w, h, [1e3 / fps] * 3)
            for n, fps0 in ((8, 200.0), (32, 100.0)) for (w, h), fps in (((320, 240), fps0), ((640, 480), fps0 / 4))]
    th = pd.DataFrame({"320x240": [162.99, 113.79], "640x480": [45.09, 30.86]}, index=pd.Index([8, 32], name="triangles"))
    t = results.table_a1(results.summarize(samples(rows)), "numba", th)
    assert list(t.index) == [8, 32]
    assert list(t.columns) == ["320x240", "320x240 thesis", "320x240 speed-up", "640x480", "640x480 thesis", "640x480 speed-up"]
    assert t.loc[8, "320x240"] == pytest.approx(200.0)
    assert t.loc[32, "640x480 speed-up"] == pytest.approx(25.0 / 30.86)


def test_table_a2_and_5_1_camera_usable():
    rows = [("a2-objects", "numba", sc, tri, w, h, [1e3 / fps] * 3)
            for sc, tri, f in (("sphere", 720, 40.0), ("cow", 5804, 12.0))
            for (w, h), fps in (((320, 240), f), ((640, 480), f / 2), ((1024, 768), f / 4))]
    s = results.summarize(samples(rows))
    th = results.thesis_tables()
    a2 = results.table_a2(s, "numba", th.get("a2"))
    assert list(a2.index) == ["320x240", "640x480", "1024x768"] and a2.loc["640x480", "pixels"] == 307200
    t = results.table_5_1(s, "numba", th.get("5.1"))
    assert t.loc["320x240", "cow_camera_usable"] == "yes"  # 12 FPS
    assert t.loc["640x480", "cow_camera_usable"] == "no"  # 6 FPS
    assert t.loc["640x480", "sphere_camera_usable"] == "yes"  # 20 FPS
    if th:
        assert t.loc["320x240", "cow_fps thesis"] == 12 and "cow_fps speed-up" in a2.columns


def test_thesis_tables_found_and_typed():
    th = results.thesis_tables()  # shipped in harness/thesis_data: always there
    assert th, "the thesis's tables ship with the package"
    assert th["a1"].loc[8, "320x240"] == pytest.approx(162.99)
    assert np.isnan(th["a1"].loc[32768, "640x480"])
    assert th["a2"].loc["1680x1050", "cow_fps"] == pytest.approx(1.33)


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


def test_rays_table_beside_fps():
    df = samples([("a2-objects", "numba", "cow", 5804, 64, 48, [2.0, 4.0, 3.0])])
    t = results.table_rays(results.summarize(df), "a2-objects")
    r = t.iloc[0]
    assert r.resolution == "64x48" and r.fps == pytest.approx(1e3 / 3) and r.mrays_per_s == pytest.approx(64 * 48 / 3e-3 / 1e6)
    assert r.spread_pct == pytest.approx(100 * (3.5 - 2.5) / 3)
