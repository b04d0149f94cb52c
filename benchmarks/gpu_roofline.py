"""Nsight Compute over the four headline frames of `cuda`: their limits and their roofline.

    python benchmarks/gpu_roofline.py                 # all four frames into $OUT (default ./out)
    python benchmarks/gpu_roofline.py --frames ao16-bunny-floor,cow --set full
    python benchmarks/gpu_roofline.py --sweep --out OUT  # the memory-bound sweep (below)

On a GPU machine with ncu. Each frame is one ncu run of `python -m rtbench.profile.target` that
profiles one launch of the frame's kernel (effects_mega: the effects megakernel; render_mega:
today's primary + shadow frame) inside the profiled frame's range, warm-up and compilation left
out. After each frame OUT holds raw/<frame>/ (ncu's CSV exports, target.json, the ncu log) and
every table and figure made from what is there so far: limits.csv (registers, occupancy and its
limiter, threads per warp instruction, top stalls), roofline.csv and roofline.png (FP32 FLOP/s
against FLOP per byte at DRAM and L2 under the roofs ncu measured), the thesis's Figures 5.5-5.7,
summary.md; status.json says how each frame went. A frame that fails (no ncu, a kernel that
crashes, a timeout) is written down and the next one runs. Exit 0: every frame profiled, 1: some,
2: none.

``--sweep``: instead, `cuda`'s primary + shadow frame (render_mega, the GPU's lbvh build) on the
bunny grid from one copy (69,451 triangles) to 47x47 (153M) at 1920x1080, each with a few metrics
and no section set (rtbench.profile.membound.METRICS: L2 and L1 hit rate, DRAM bytes and throughput,
duration, the L2 size), so a frame takes seconds; OUT then holds raw/<frame>/, memory_bound.csv and
memory_bound.png (rtbench.profile.membound), the profile the big-scenes report shows from
RUN/memory-bound/.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import traceback
from pathlib import Path

try:
    import rtbench  # noqa: F401
except ImportError:  # run from a checkout without installing
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

# The headline frames (the targets of the effects and the megakernel): name -> how to render it.
FRAMES = [
    {"name": "ao16-bunny-floor-1920x1080", "label": "AO 16 spp, stanford-bunny+floor 1920x1080",
     "scene": "stanford-bunny+floor", "width": 1920, "height": 1080,
     "effects": {"effects": "ao", "spp": 16, "depth": 0}, "kernel": "effects_mega"},
    {"name": "glass-cow-mirror-1024x768", "label": "glass cow on a mirror floor, depth 4, 1024x768",
     "scene": "cow+floor", "width": 1024, "height": 768,
     "effects": {"effects": "reflection,refraction,shadows", "spp": 1, "depth": 4, "material": "glass,mirror"},
     "kernel": "effects_mega"},
    {"name": "bunny-1920x1080", "label": "stanford-bunny 1920x1080, primary + shadow",
     "scene": "stanford-bunny", "width": 1920, "height": 1080, "effects": None, "kernel": "render_mega"},
    {"name": "cow-1024x768", "label": "cow 1024x768, primary + shadow",
     "scene": "cow", "width": 1024, "height": 768, "effects": None, "kernel": "render_mega"},
]

# The memory-bound sweep (--sweep): today's frame as the scene outgrows the L2, the BVH built on the GPU.
SWEEP = [{"name": f"bunny-grid-{n}x{n}-1920x1080", "label": f"grid:stanford-bunny:{n}x{n} 1920x1080, primary + shadow",
          "scene": f"grid:stanford-bunny:{n}x{n}", "width": 1920, "height": 1080, "effects": None,
          "kernel": "render_mega", "builder": "lbvh"} for n in (1, 4, 12, 32, 47)]


def _write_json(path: Path, data) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=2, default=str), encoding="utf-8")
    os.replace(tmp, path)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=os.environ.get("OUT", "out"), help="output folder (default $OUT or ./out)")
    p.add_argument("--frames", default=None, help="comma-separated frame names (default all): "
                   + ", ".join(f["name"] for f in FRAMES) + "; with --sweep: "
                   + ", ".join(f["name"] for f in SWEEP))
    p.add_argument("--sweep", action="store_true", help="the memory-bound sweep: the bunny grid's sizes, "
                   "a few metrics each (memory_bound.csv, memory_bound.png)")
    p.add_argument("--backend", default="cuda")
    p.add_argument("--set", default=None, help="ncu section set (default full: stalls and source counters; "
                   "with --sweep none, only its metrics)")
    p.add_argument("--timeout", type=int, default=150, help="seconds one frame's ncu run may take (default 150)")
    p.add_argument("--models", default=os.environ.get("RTBENCH_MODELS"))
    a = p.parse_args(argv)

    from rtbench import profile as prof
    from rtbench.core.errors import RtbenchError

    from rtbench.profile import membound

    frames = SWEEP if a.sweep else FRAMES
    section_set = a.set or (None if a.sweep else "full")
    metrics = membound.METRICS if a.sweep else None
    write_outputs = membound.write_outputs if a.sweep else prof.write_outputs
    if a.frames:
        want = [n.strip() for n in a.frames.split(",") if n.strip()]
        bad = [n for n in want if n not in {f["name"] for f in frames}]
        if bad:
            print(f"gpu_roofline: error: unknown frame '{bad[0]}'; valid: {', '.join(f['name'] for f in frames)}",
                  file=sys.stderr)
            return 2
        frames = [f for f in frames if f["name"] in want]
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    status = {}
    for f in frames:
        t0 = time.perf_counter()
        name = f"{a.backend}-{f['name']}"
        try:
            prof.profile_backend(a.backend, f["scene"], f["width"], f["height"], out / "raw" / name, models=a.models,
                                 builder=f.get("builder", "binned"), warmup=2, frames=1,
                                 kernel_regex=f"^{f['kernel']}$", launch_count=1, from_start=False,
                                 section_set=section_set, timeout=a.timeout, effects=f["effects"],
                                 label=f["label"], metrics=metrics)
            status[name] = {"status": "profiled"}
        except RtbenchError as e:
            status[name] = {"status": f"failed: {e}"}
        except Exception as e:  # one frame's surprise leaves the others
            status[name] = {"status": f"failed: {type(e).__name__}: {e}", "traceback": traceback.format_exc()}
        status[name]["seconds"] = round(time.perf_counter() - t0, 1)
        print(f"gpu_roofline: {name}: {status[name]['status']} ({status[name]['seconds']} s)", flush=True)
        try:  # every table and figure of what is there so far
            for line in write_outputs(out):
                print("  " + line, flush=True)
        except Exception as e:
            status[name]["outputs"] = f"failed: {type(e).__name__}: {e}"
        _write_json(out / "status.json", status)
    ok = sum(s["status"] == "profiled" for s in status.values())
    made = "memory_bound.csv and memory_bound.png" if a.sweep else "tables, roofline.png and summary.md"
    print(f"gpu_roofline: {ok} of {len(status)} frames profiled; {made} in {out}/")
    return 0 if ok == len(status) else (1 if ok else 2)


if __name__ == "__main__":
    sys.exit(main())
