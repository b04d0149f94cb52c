"""A/B frame times of one backend from two source trees, interleaved in one process tree on one
GPU: is a refactor's kernel within noise of the kernel before it?

    python benchmarks/ab_frames.py --a /tmp/base-dev --b /tmp/rtbench-dev --backend cuda \
        --scenes cow,stanford-bunny,plane:2097152 --res 1024x768,1920x1080 --rounds 5 --out ab.json

--a/--b are folders holding an importable `rtbench` (a checkout's src/, e.g. of `git worktree add`).
Each round runs A then B (then B then A in the next, so drift is not one-sided) as child
processes; each child times --frames frames per cell after --warmup untimed ones (the backend's
frame_ms: CUDA events behind the GPU gate). Reported: per cell and tree the median of all frames,
the IQR, each round's median, and B/A.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

CHILD = r"""
import json, sys
import numpy as np
from rtbench import tracers
from rtbench.core.scenes import load_scene
from rtbench.core.bvh import build
from rtbench.core.camera import frame
args = json.loads(sys.argv[1])
be = tracers.get(args["backend"])
be.warm_up()
out = {}
for spec in args["scenes"]:
    scene = load_scene(spec)
    prep = be.prepare(scene, bvh=build(scene, "binned"))
    for w, h in args["res"]:
        cam = frame(scene, w, h)
        for _ in range(args["warmup"]):
            be.render(prep, cam, w, h)
        ms = [be.render(prep, cam, w, h).timings["frame_ms"] for _ in range(args["frames"])]
        out[f"{spec} {w}x{h}"] = ms
    del prep
print("RESULT " + json.dumps(out))
"""


def child(tree, cfg):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([tree] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]))
    r = subprocess.run([sys.executable, "-c", CHILD, json.dumps(cfg)], capture_output=True, text=True, env=env, timeout=600)
    for line in r.stdout.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line[7:])
    raise SystemExit(f"child for {tree} failed (exit {r.returncode}): {r.stderr[-1500:]}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--a", required=True)
    ap.add_argument("--b", required=True)
    ap.add_argument("--backend", default="cuda")
    ap.add_argument("--scenes", default="cow,stanford-bunny,plane:2097152")
    ap.add_argument("--res", default="1024x768,1920x1080")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--out", default="ab.json")
    a = ap.parse_args()
    cfg = {"backend": a.backend, "scenes": a.scenes.split(","), "frames": a.frames, "warmup": a.warmup,
           "res": [[int(v) for v in r.split("x")] for r in a.res.split(",")]}
    rounds = {"a": [], "b": []}
    for i in range(a.rounds):
        order = ("a", "b") if i % 2 == 0 else ("b", "a")
        for t in order:
            rounds[t].append(child(getattr(a, t), cfg))
            print(f"round {i + 1} {t} done", flush=True)
    cells = {}
    for key in rounds["a"][0]:
        row = {}
        for t in ("a", "b"):
            allms = [m for r in rounds[t] for m in r[key]]
            q = statistics.quantiles(allms, n=4)
            row[t] = {"median_ms": statistics.median(allms), "iqr_ms": q[2] - q[0],
                      "round_medians_ms": [statistics.median(r[key]) for r in rounds[t]]}
        row["b_over_a"] = row["b"]["median_ms"] / row["a"]["median_ms"]
        cells[key] = row
        print(f"{key:32s} A {row['a']['median_ms']:.4f} ms  B {row['b']['median_ms']:.4f} ms  B/A {row['b_over_a']:.3f}")
    meta = {"backend": a.backend, "a": a.a, "b": a.b, "rounds": a.rounds, "frames": a.frames, "warmup": a.warmup,
            "a_commit": os.environ.get("AB_A_COMMIT"), "b_commit": os.environ.get("RTBENCH_COMMIT")}
    try:
        meta["gpu"] = subprocess.run(["nvidia-smi", "--query-gpu=name,driver_version,clocks.sm,clocks.mem,temperature.gpu",
                                      "--format=csv,noheader"], capture_output=True, text=True).stdout.strip()
    except OSError:
        pass
    with open(a.out, "w", encoding="utf-8") as f:
        json.dump({"meta": meta, "cells": cells}, f, indent=1)


if __name__ == "__main__":
    main()
