"""Record the run-to-run noise compare-runs is tested against (tests/data/noise/).

Runs one tiny experiment (20 cells: 2 CPU backends x 5 scenes x 2 resolutions) with --rounds 3,
``--runs`` times into OUT/same-N (one commit, one machine), then ``--runs`` times with a real
10% slowdown in numba (OUT/slow-N): each numba frame busy-waits for a tenth of its own frame time,
and that wait is part of the frame's time. Only samples.csv and metadata.json are kept.

    python benchmarks/noise_runs.py tests/data/noise --runs 3

``--model RUN`` instead writes a noise model (JSON) of RUN's a2-objects cells of two backends:
per cell its median frame time and its frames' log residuals, and the spread of its rounds'
medians when RUN has rounds (else the frames' robust spread stands in for it, a conservative
guess: rounds are then taken to move as much as single frames do):

    python benchmarks/noise_runs.py tests/data/noise_model.json --model results/gpu-full --backends cuda,numba
"""

from __future__ import annotations

import argparse
import io
import shutil
import tempfile
import time
from pathlib import Path

EXPERIMENT = """
title = "noise"
kind = "fps"
scenes = ["plane:8", "plane:512", "sphere", "cow", "teapot"]
resolutions = ["160x120", "320x240"]
warmup = 1
repeats = 5
"""


def slow_numba(factor: float = 0.10):
    """Make numba's frames really slower by ``factor``: a busy wait inside the frame's time."""
    from rtbench.tracers import numba_cpu

    cls = next(c for c in vars(numba_cpu).values() if isinstance(c, type) and getattr(c, "name", None) == "numba")
    real = cls.render

    def render(self, *a, **k):
        fr = real(self, *a, **k)
        ms = float(fr.timings["frame_ms"])
        t0 = time.perf_counter()
        while (time.perf_counter() - t0) * 1e3 < factor * ms:
            pass
        fr.timings["frame_ms"] = ms + (time.perf_counter() - t0) * 1e3
        return fr

    cls.render = render
    return lambda: setattr(cls, "render", real)


def noise_model(run, backends, experiment="a2-objects") -> dict:
    import numpy as np
    import pandas as pd

    from rtbench import results

    df = pd.read_csv(Path(run) / "samples.csv")
    meta = results.read_json(Path(run) / "metadata.json")
    df = df[(df.experiment == experiment) & df.backend.isin(backends)]
    if "round" not in df.columns:
        df["round"] = 0
    cells = []
    for (b, kind, scene, w, h), g in df.groupby(["backend", "kind", "scene", "width", "height"]):
        lf = np.log(g.frame_ms.to_numpy(float))
        rounds = np.log(g.groupby("round").frame_ms.median().to_numpy(float))
        robust = float(1.4826 * np.median(np.abs(lf - np.median(lf))))
        cells.append({"backend": b, "kind": kind, "scene": scene, "width": int(w), "height": int(h),
                      "median_ms": float(np.exp(np.median(lf))), "log_residuals": (lf - np.median(lf)).round(5).tolist(),
                      "round_log_sd": float(rounds.std(ddof=1)) if len(rounds) >= 2 else robust,
                      "round_log_sd_from": "rounds" if len(rounds) >= 2 else "frames (no rounds in the run)"})
    return {"source": str(run), "machine": meta.get("machine", {}).get("label"),
            "commit": (meta.get("git") or {}).get("commit"), "experiment": experiment, "cells": cells}


def main():
    import json

    from rtbench import runner

    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--same-only", action="store_true", help="only the same-commit runs")
    ap.add_argument("--model", default=None, help="write a noise model of this run folder to OUT instead")
    ap.add_argument("--backends", default="cuda,numba")
    args = ap.parse_args()
    out = Path(args.out)
    if args.model:
        out.write_text(json.dumps(noise_model(args.model, args.backends.split(",")), indent=1) + "\n", encoding="utf-8")
        return
    with tempfile.TemporaryDirectory() as tmp:
        exp = Path(tmp) / "noise.toml"
        exp.write_text(EXPERIMENT, encoding="utf-8")
        for name in [f"same-{i + 1}" for i in range(args.runs)] + [f"slow-{i + 1}" for i in range(0 if args.same_only else args.runs)]:
            undo = slow_numba() if name.startswith("slow") else None
            try:
                run = Path(tmp) / name
                runner.run([str(exp)], run, backends="numba,embree", rounds=args.rounds, stream=io.StringIO(),
                           argv=["benchmarks/noise_runs.py", name])
                from rtbench import results

                results.write_tables(run)
            finally:
                if undo:
                    undo()
            (out / name).mkdir(parents=True, exist_ok=True)
            for f in ("samples.csv", "metadata.json"):
                shutil.copy(run / f, out / name / f)
            print(name, "done")


if __name__ == "__main__":
    main()
