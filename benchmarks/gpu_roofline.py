"""Nsight Compute over the four headline frames of `cuda`: their limits and their roofline.

    python benchmarks/gpu_roofline.py                 # all four frames into $OUT (default ./out)
    python benchmarks/gpu_roofline.py --frames ao16-bunny-floor,cow --set full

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


def _write_json(path: Path, data) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=2, default=str), encoding="utf-8")
    os.replace(tmp, path)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=os.environ.get("OUT", "out"), help="output folder (default $OUT or ./out)")
    p.add_argument("--frames", default=None, help="comma-separated frame names (default all): "
                   + ", ".join(f["name"] for f in FRAMES))
    p.add_argument("--backend", default="cuda")
    p.add_argument("--set", default="full", help="ncu section set (default full: stalls and source counters)")
    p.add_argument("--timeout", type=int, default=150, help="seconds one frame's ncu run may take (default 150)")
    p.add_argument("--models", default=os.environ.get("RTBENCH_MODELS"))
    a = p.parse_args(argv)

    from rtbench import profile as prof
    from rtbench.core.errors import RtbenchError

    frames = FRAMES
    if a.frames:
        want = [n.strip() for n in a.frames.split(",") if n.strip()]
        bad = [n for n in want if n not in {f["name"] for f in FRAMES}]
        if bad:
            print(f"gpu_roofline: error: unknown frame '{bad[0]}'; valid: {', '.join(f['name'] for f in FRAMES)}",
                  file=sys.stderr)
            return 2
        frames = [f for f in FRAMES if f["name"] in want]
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    status = {}
    for f in frames:
        t0 = time.perf_counter()
        name = f"{a.backend}-{f['name']}"
        try:
            prof.profile_backend(a.backend, f["scene"], f["width"], f["height"], out / "raw" / name, models=a.models,
                                 warmup=2, frames=1, kernel_regex=f"^{f['kernel']}$", launch_count=1,
                                 from_start=False, section_set=a.set, timeout=a.timeout, effects=f["effects"],
                                 label=f["label"])
            status[name] = {"status": "profiled"}
        except RtbenchError as e:
            status[name] = {"status": f"failed: {e}"}
        except Exception as e:  # one frame's surprise leaves the others
            status[name] = {"status": f"failed: {type(e).__name__}: {e}", "traceback": traceback.format_exc()}
        status[name]["seconds"] = round(time.perf_counter() - t0, 1)
        print(f"gpu_roofline: {name}: {status[name]['status']} ({status[name]['seconds']} s)", flush=True)
        try:  # every table and figure of what is there so far
            for line in prof.write_outputs(out):
                print("  " + line, flush=True)
        except Exception as e:
            status[name]["outputs"] = f"failed: {type(e).__name__}: {e}"
        _write_json(out / "status.json", status)
    ok = sum(s["status"] == "profiled" for s in status.values())
    print(f"gpu_roofline: {ok} of {len(status)} frames profiled; tables, roofline.png and summary.md in {out}/")
    return 0 if ok == len(status) else (1 if ok else 2)


if __name__ == "__main__":
    sys.exit(main())
