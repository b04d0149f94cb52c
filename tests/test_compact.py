"""A compacted run (RUN/cells.npz, `rtbench compact`) reads back as the run it was: the same cell
records, the same load_run frames, the same report; the committed runs are compacted and small."""

from __future__ import annotations

import io
import json
import math
import shutil
import subprocess
from pathlib import Path

import pandas as pd
import pytest

from rtbench import api, compact, compare_runs, outputs, results, runner
from support import cli

ROOT = Path(__file__).resolve().parents[1]
MAX_TRACKED_OUTPUTS = 8_000_000  # bytes under results/

TINY = """
title = "tiny"
kind = "fps"
scenes = ["sphere", "plane:8"]
resolutions = ["32x24", "40x30"]
warmup = 0
repeats = 3
"""




@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    d = tmp_path_factory.mktemp("compact")
    (d / "tiny.toml").write_text(TINY)
    out = d / "run"
    runner.run([str(d / "tiny.toml")], out, backends="numba", stream=io.StringIO(), rounds=2,
               argv=["rtbench", "run", "tiny"])
    outputs.make(out)
    return out


def canonical(records):
    return json.dumps([(Path(f).name, r) for f, r in records], sort_keys=True)


def test_records_of_every_shape_round_trip():
    recs = [
        ("a.json", {"cell": {"experiment": "e", "backend": "b", "round": 0, "options": [["k", [1, 2]]]},
                    "seconds": 1.5, "git": {"commit": "c0ffee", "dirty": False},
                    "tables": {"samples": [{"frame_ms": 1.0, "rays": 10, "note": None, "ok": True, "x": 2},
                                           {"frame_ms": float("nan"), "rays": 2 ** 62, "ok": False, "x": 2.5,
                                            "extra": {"nested": [1, "two"]}, "s": "ü\x00x"}],
                               "empty": []}}),
        ("b.json", {"cell": {"experiment": "e", "backend": "c"}, "state": None,
                    "tables": {"other": [{"v": -0.0, "w": "same"}, {"w": "same"}], "samples": []}}),
    ]
    back = compact.unpack(compact.pack(recs))
    assert [n for n, _ in back] == ["a.json", "b.json"]
    assert json.dumps(back, sort_keys=True) == json.dumps(recs, sort_keys=True)
    r0 = back[0][1]["tables"]["samples"]
    assert math.isnan(r0[1]["frame_ms"]) and type(r0[0]["x"]) is int and type(r0[1]["x"]) is float
    assert type(r0[0]["ok"]) is bool and "note" in r0[0] and "note" not in r0[1]
    assert list(back[1][1]["tables"]) == ["other", "samples"]  # each record's table order
    assert math.copysign(1, back[1][1]["tables"]["other"][0]["v"]) == -1


def test_a_compacted_run_loads_as_before(tiny, tmp_path, capsys):
    before = api.load_run(tiny)
    records = results.read_cells(tiny)[0]
    run = tmp_path / "run"
    shutil.copytree(tiny, run)
    rc, out, err = cli(["compact", run], capsys)
    assert rc == 0, err
    assert "cells into" in out
    assert not (run / "cells").exists() and not (run / "samples.csv").exists() and (run / "cells.npz").is_file()
    assert canonical(results.read_cells(run)[0]) == canonical(records)
    after = api.load_run(run)
    for name in ("samples", "summary", "state"):
        pd.testing.assert_frame_equal(getattr(before, name), getattr(after, name))
    assert before.metadata == after.metadata and before.tables.keys() == after.tables.keys()
    for k in before.tables:
        pd.testing.assert_frame_equal(before.tables[k], after.tables[k])
    assert results.run_status(run, after.metadata) == results.run_status(tiny, before.metadata)
    assert api.export(run, "pyperf") == api.export(tiny, "pyperf")
    c = compare_runs.compare_runs(tiny, run)
    assert c.exit_code == 0 and len(c.table) == len(before.summary)
    # a second compaction keeps the same records (it reads cells.npz back in)
    assert cli(["compact", run], capsys)[0] == 0
    assert canonical(results.read_cells(run)[0]) == canonical(records)


def test_compact_of_no_run_is_one_line(tmp_path, capsys):
    rc, _, err = cli(["compact", tmp_path / "nothing"], capsys)
    assert rc not in (0, None) and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "metadata.json").write_text("{}")
    (tmp_path / "r" / "cells.npz").write_bytes(b"not a zip")
    rc, _, err = cli(["report", tmp_path / "r", "--out-dir", tmp_path / "rep"], capsys)
    assert rc not in (0, None) and "Traceback" not in err and len(err.strip().splitlines()) == 1, err


def committed_runs():
    return sorted(p.parent for p in (ROOT / "results").glob("*/cells.npz"))


def test_committed_runs_are_compacted():
    runs = committed_runs()
    assert runs, "no compacted run under results/"
    for r in runs:
        assert not (r / "cells").exists(), f"{r}: cells/ beside cells.npz"


def test_report_of_a_committed_compacted_run(tmp_path, capsys):
    src = ROOT / "results" / "gpu-rounds-a"
    if not (src / "cells.npz").is_file():
        pytest.skip("results/gpu-rounds-a is not in this checkout")
    run = tmp_path / "gpu-rounds-a"
    shutil.copytree(src, run)  # the report rebuilds samples.csv and figures/ in the folder: not in the checkout's
    rc, out, err = cli(["report", run, "--html", "--out-dir", tmp_path / "rep"], capsys)
    assert rc == 0, err
    html = (tmp_path / "rep" / "gpu-rounds-a.html").read_text(encoding="utf-8")
    assert "Table 5.1" in html or "table_5_1" in html
    assert len(api.load_run(run).samples) == len(pd.read_csv(run / "samples.csv"))


def test_tracked_outputs_stay_small():
    try:
        r = subprocess.run(["git", "ls-files", "-z", "results"], cwd=ROOT, capture_output=True, timeout=60)
    except (OSError, subprocess.SubprocessError):
        pytest.skip("no git here")
    if r.returncode != 0:
        pytest.skip("not a git checkout")
    files = [ROOT / f for f in r.stdout.decode().split("\0") if f]
    total = sum(f.stat().st_size for f in files if f.is_file())
    assert total <= MAX_TRACKED_OUTPUTS, f"results/ tracks {total / 1e6:.1f} MB in {len(files)} files"
    tracked = subprocess.run(["git", "ls-files", "reports", "runs"], cwd=ROOT, capture_output=True, text=True).stdout
    assert not tracked.strip(), "reports/ and runs/ are built on demand, never committed"
