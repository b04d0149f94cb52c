"""compare-runs: the tests it uses, rounds, drift, warnings, order, exit codes; and its two
targets: reruns of one commit flag at most 1 cell in 20 per pair, a real 10% slowdown of one
backend is flagged in every pair (recorded runs and a noise model recorded from a device run)."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from rtbench import compare_runs as cr
from rtbench.cli import main
from rtbench.core.errors import RtbenchError

DATA = Path(__file__).parent / "data"


def test_mann_whitney_matches_known_values():
    # Reference values (scipy.stats.mannwhitneyu, exact, two-sided).
    assert cr.mann_whitney([1, 2, 3, 4, 5], [6, 7, 8, 9, 10]) == (0.0, pytest.approx(2 / 252))
    assert cr.mann_whitney([1, 3, 5, 7], [2, 4, 6, 8])[1] == pytest.approx(0.6857142857)
    assert cr.mann_whitney([1, 2, 3], [4, 5, 6])[1] == pytest.approx(0.1)
    rng = np.random.default_rng(1)
    assert cr.mann_whitney(rng.normal(0, 1, 40), rng.normal(2, 1, 40))[1] < 1e-6  # normal approximation
    assert cr.mann_whitney([1, 1, 2, 2], [1, 2, 1, 2])[1] > 0.5  # ties


def test_student_t_and_welch_match_tables():
    # two-sided 5% critical values of Student's t (any statistics table)
    for t, df in ((12.7062, 1), (2.77645, 4), (2.22814, 10), (1.95996, 1e6)):
        assert cr.t_two_sided_p(t, df) == pytest.approx(0.05, abs=2e-5)
    assert cr.t_two_sided_p(0.0, 5) == pytest.approx(1.0)
    # scipy.stats.ttest_ind([1, 2, 3], [4, 5, 6], equal_var=False): t 3.674, df 4, p 0.02131
    t, df, p = cr.welch([1, 2, 3], [4, 5, 6])
    assert (t, df, p) == (pytest.approx(3.6742, abs=1e-4), pytest.approx(4.0), pytest.approx(0.021312, abs=1e-5))
    assert cr.welch([1, 2, 3], [4, 5, 6], floor_a=4, floor_b=4)[2] > 0.1  # a run's typical variance as floor
    assert cr.welch([1, 1], [1, 1])[2] == 1.0 and cr.welch([1, 1], [2, 2])[2] == 0.0
    assert math.isnan(cr.welch([1], [2, 3])[2])


# ---------------------------------------------------------------- fake runs

def write_run(path, rows, commit="c0ffee", machine=None):
    path.mkdir(parents=True)
    meta = {"schema_version": 1, "git": {"commit": commit},
            "machine": machine or {"cpu": "Xeon", "cores": 16, "gpu": {"gpu": "NVIDIA H200", "nvidia_driver": "580"}}}
    (path / "metadata.json").write_text(json.dumps(meta))
    pd.DataFrame(rows).to_csv(path / "samples.csv", index=False)
    return path


def cell_rows(backend, scene, w, h, rounds, kind="gpu"):
    """rows of one cell; ``rounds``: a list of lists of frame times."""
    return [{"experiment": "e", "backend": backend, "kind": kind, "scene": scene, "triangles": 1, "width": w,
             "height": h, "block": "", "round": r, "repeat": i, "frame_ms": ms}
            for r, frames in enumerate(rounds) for i, ms in enumerate(frames)]


MODEL = json.loads((DATA / "noise_model.json").read_text())


def simulate(path, seed, drift=1.0, slow=None, rounds=3, frames=10, commit="c0ffee"):
    """A run from the recorded noise model: per cell its median x the run's drift x a slowdown x a
    round's shift (lognormal, the cell's recorded round spread) x its recorded frame residuals
    drawn with replacement."""
    rng = np.random.default_rng(seed)
    rows = []
    for c in MODEL["cells"]:
        base = c["median_ms"] * drift * (slow or {}).get(c["backend"], 1.0)
        res = np.asarray(c["log_residuals"])
        rs = []
        for _ in range(rounds):
            shift = rng.normal(0, c["round_log_sd"])
            rs.append(list(base * np.exp(shift + rng.choice(res, frames))))
        rows += cell_rows(c["backend"], c["scene"], c["width"], c["height"], rs, c["kind"])
    return write_run(path, rows, commit)


# ---------------------------------------------------------------- the two targets

def flagged(c):
    return c.table[c.table.verdict == "slower"]


def test_reruns_of_one_commit_flag_at_most_one_cell_in_20_per_pair(tmp_path):
    # Recorded: three real runs on a shared 2-core VM (rounds move by up to x2-x4).
    same = [DATA / "noise" / f"same-{i}" for i in (1, 2, 3)]
    for a, b in itertools.permutations(same, 2):
        c = cr.compare_runs(a, b)
        assert len(c.table) == 20 and len(flagged(c)) <= 1 and not c.slower_backends, c.format()
    # Simulated from the device run's noise model: three reruns, the third on a machine 27% slower
    # (the case), ten seeds, 30 pairs. A t-test on three rounds is a statistical rule, not
    # a guarantee: the rate is the target (at most 1 cell in 20 per pair on average, no backend
    # flagged, at most 1 pair in 10 with two cells; 80 pairs measured: 0.075 cells a pair).
    counts = []
    for seed in range(10):
        runs = [simulate(tmp_path / f"s{seed}-{i}", seed * 10 + i, drift=d) for i, d in enumerate((1.0, 1.0, 1.27))]
        for a, b in itertools.combinations(runs, 2):
            c = cr.compare_runs(a, b)
            counts.append(len(flagged(c)))
            assert len(flagged(c)) <= 2 and not c.slower_backends, c.format()
            if b.name.endswith("-2"):  # against the slow machine: drift, said once
                assert c.drift and c.drift[0]["factor"] == pytest.approx(1.27, rel=0.03), c.format()
                assert "drift: every cell x1.2" in c.format() or "drift: 1" in c.format()
                assert "the machine, not the code" in c.format()
    assert np.mean(counts) <= 1 and sum(n > 1 for n in counts) <= len(counts) / 10, counts


def test_ten_percent_slowdown_of_one_backend_is_flagged_in_every_pair(tmp_path):
    # Measured over 80 simulated pairs (one side 27% drift in a third of them): cuda flagged as a
    # backend in 79, 7.8 of its 10 cells on average; one pair lost it, where numba's noisy cells
    # put the drift at x1.33 for a true x1.27 and cuda's x1.40 read as x1.05 against it.
    for seed in range(5):
        base = [simulate(tmp_path / f"a{seed}-{i}", 100 + seed * 10 + i, drift=d) for i, d in enumerate((1.0, 1.0, 1.27))]
        slow = [simulate(tmp_path / f"b{seed}-{i}", 200 + seed * 10 + i, drift=d, slow={"cuda": 1.10})
                for i, d in enumerate((1.27, 1.0, 1.0))]
        for a, b in itertools.product(base, slow):
            c = cr.compare_runs(a, b)
            f = flagged(c)
            assert c.slower_backends == ["cuda"] and c.exit_code == 1, c.format()
            assert (f.backend == "cuda").sum() >= 1 and (f.backend != "cuda").sum() <= 1, c.format()  # 10 cells each


def test_cpu_drift_is_not_applied_to_gpu_cells(tmp_path):
    # The H200 device run (results/gpu-rounds-a, -b: one commit, back to back): the host's CPU
    # cells x0.91, the GPU-timed cells x1.00. One drift for all made every cuda cell "x1.10 slower".
    rng = np.random.default_rng(5)

    def run(name, cpu):
        rows = []
        for b, kind, f in (("cuda", "gpu", 1.0), ("embree", "cpu", cpu), ("numba", "cpu", cpu)):
            for s in ("cow", "sphere"):
                for w in (320, 640, 800, 1024, 1680):
                    rows += cell_rows(b, s, w, w * 3 // 4,
                                      [list(f * w * 1e-3 * (1 + 0.01 * rng.standard_normal(5))) for _ in range(3)], kind)
        return write_run(tmp_path / name, rows)

    c = cr.compare_runs(run("a", 1.0), run("b", 0.91))
    assert c.exit_code == 0 and len(flagged(c)) == 0 and not c.slower_backends, c.format()
    assert [(d["kind"], round(d["factor"], 2)) for d in c.drift] == [("cpu", 0.91)], c.format()
    assert "drift: every cpu cell x0.91" in c.format()
    g = c.table[c.table.kind == "gpu"]
    assert (g.ratio == g.raw_ratio).all() and g.ratio.between(0.97, 1.03).all()


# ---------------------------------------------------------------- rules

def test_uniform_shift_is_drift_not_ten_regressions(tmp_path):
    rng = np.random.default_rng(3)

    def run(name, factor, commit="c0ffee"):
        rows = []
        for b, s in itertools.product(("cuda", "optix"), ("plane:8", "plane:128", "cow", "sphere", "plane:32")):
            rows += cell_rows(b, s, 64, 48, [list(factor * (1 + 0.01 * rng.standard_normal(5))) for _ in range(3)])
        return write_run(tmp_path / name, rows, commit)

    a, b = run("a", 1.0), run("b", 1.27)
    c = cr.compare_runs(a, b)
    assert c.exit_code == 0 and len(flagged(c)) == 0
    assert c.drift[0]["cells"] == 10 and "drift: every cell x1.27" in c.format()
    assert "the machine, not the code" in c.format()
    assert (c.table.ratio.between(0.95, 1.05)).all() and (c.table.raw_ratio > 1.2).all()
    # the same shift between two commits: undecided (exit 3), never silently fine
    c = cr.compare_runs(a, run("b2", 1.27, commit="beef"))
    assert c.exit_code == 3 and "a change every cell shares" in c.format()
    # without drift removal, every cell is slower
    c = cr.compare_runs(a, b, drift=False)
    assert len(flagged(c)) == 10 and c.exit_code == 1


def test_one_round_uses_frames_and_never_a_hidden_rule(tmp_path):
    a = write_run(tmp_path / "a", cell_rows("numba", "cow", 64, 48, [[10, 10.2, 9.9, 10.1, 10.05]])
                  + cell_rows("numba", "sphere", 64, 48, [[1.0, 1.1]]))
    b = write_run(tmp_path / "b", cell_rows("numba", "cow", 64, 48, [[15, 15.2, 14.9, 15.1, 15.05]])
                  + cell_rows("numba", "sphere", 64, 48, [[2.0, 2.1]]))
    c = cr.compare_runs(a, b)
    t = c.table.set_index("scene")
    assert t.loc["cow", "verdict"] == "slower" and t.loc["cow", "test"] == "Mann-Whitney U on frames"
    assert t.loc["cow", "p"] == pytest.approx(2 / 252)
    # 2 frames against 2: p < 0.05 is out of reach; disjoint ranges do not decide it
    assert t.loc["sphere", "verdict"] == "not testable" and math.isnan(t.loc["sphere", "p"])
    assert any("one round" in w for w in c.warnings)
    text = c.format()
    assert "Mann-Whitney U on the frames" in text and "alpha = 0.05" in text and "asv" in text and "pyperf" in text


def test_verdict_always_agrees_with_the_printed_p(tmp_path):
    runs = [simulate(tmp_path / f"r{i}", i, slow={"numba": 1.3} if i else None) for i in range(2)]
    t = cr.compare_runs(*runs).table
    sig = t.p < 0.05
    assert (~(t.verdict.isin(["slower", "faster"])) | sig).all()
    assert ((t.verdict == "slower") == (sig & (t.ratio > 1.05))).all()


def test_warnings_name_machine_gpu_driver_and_commit(tmp_path):
    rows = cell_rows("cuda", "cow", 64, 48, [[1, 1.01, 0.99]] * 3)
    a = write_run(tmp_path / "a", rows, "aaaa1111", {"cpu": "Xeon", "cores": 16, "gpu": {"gpu": "NVIDIA H100", "nvidia_driver": "570"}})
    b = write_run(tmp_path / "b", rows, "bbbb2222", {"cpu": "EPYC", "cores": 16, "gpu": {"gpu": "NVIDIA H200", "nvidia_driver": "580"}})
    w = " | ".join(cr.compare_runs(a, b).warnings)
    assert "CPU differs: A Xeon, B EPYC" in w and "GPU differs: A NVIDIA H100, B NVIDIA H200" in w
    assert "NVIDIA driver differs" in w and "commits differ: A aaaa1111, B bbbb2222" in w
    assert not cr.compare_runs(a, a).warnings


def test_cells_sort_numerically(tmp_path):
    rows = []
    for s in ("plane:8", "plane:128", "plane:32", "cow"):
        for w, h in ((1024, 768), (320, 240)):
            rows += cell_rows("numba", s, w, h, [[1, 1.1, 0.9]] * 2)
    a = write_run(tmp_path / "a", rows)
    t = cr.compare_runs(a, a).table
    assert list(dict.fromkeys(t.scene)) == ["cow", "plane:8", "plane:32", "plane:128"]
    assert list(t.width[:2]) == [320, 1024]


def test_cli_exit_codes_json_and_csv(tmp_path, capsys):
    a = simulate(tmp_path / "a", 1)
    b = simulate(tmp_path / "b", 2, slow={"cuda": 1.25})
    assert main(["compare-runs", str(a), str(a)]) == 0
    assert "no cell of B slower" in capsys.readouterr().out
    assert main(["compare-runs", str(a), str(b), "--csv", str(tmp_path / "c.csv")]) == 1
    out = capsys.readouterr().out
    assert "of 20 cells of B slower than A" in out and "rule:" in out and (tmp_path / "c.csv").is_file()
    assert main(["compare-runs", str(a), str(b), "--json"]) == 1
    j = json.loads(capsys.readouterr().out)
    assert j["exit_code"] == 1 and j["alpha"] == 0.05 and j["threshold"] == 1.05 and "Welch" in j["rule"]
    assert {c["backend"] for c in j["cells"] if c["verdict"] == "slower"} == {"cuda"}
    assert set(j["exit_codes"]) == {"0", "1", "2", "3"}
    assert main(["compare-runs", str(a), str(b), "--threshold", "1.6"]) == 0
    capsys.readouterr()
    with pytest.raises(SystemExit):
        main(["compare-runs", "--help"])
    assert "Exits 1 when B is slower" in capsys.readouterr().out  # the codes themselves: rtbench --help


def test_bad_inputs_are_one_line(tmp_path, capsys):
    a = write_run(tmp_path / "a", cell_rows("numba", "cow", 8, 8, [[1, 2]]))
    b = write_run(tmp_path / "b", cell_rows("numba", "sphere", 8, 8, [[1, 2]]))
    with pytest.raises(RtbenchError, match="no cell in common"):
        cr.compare_runs(a, b)
    for bad in (0.9, float("nan"), float("inf")):
        with pytest.raises(RtbenchError, match="threshold"):
            cr.compare_runs(a, a, threshold=bad)
    with pytest.raises(RtbenchError, match="alpha"):
        cr.compare_runs(a, a, alpha=float("nan"))
    assert main(["compare-runs", str(a), str(tmp_path / "nope")]) == 2
    assert "no such run folder" in capsys.readouterr().err
