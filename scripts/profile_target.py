"""The small program Nsight Compute launches: prepare a scene, warm up, render the profiled frames.

Only the frames between cudaProfilerStart and cudaProfilerStop are profiled (ncu runs with
``--profile-from-start off``), so build, upload, JIT and warm-up kernels stay out of the report
without guessing launch counts. Writes a JSON of what was rendered (rays and counters of the
profiled frames, the unprofiled warm-up timings, device facts) and the per-pixel heat map.

    python3 scripts/profile_target.py --scene cow --backend cuda-thesis --width 1024 --height 768 \
        --meta target.json --heat heat.npz
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as a plain script from a checkout
    sys.path.insert(0, str(ROOT))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scene", required=True)
    p.add_argument("--backend", required=True)
    p.add_argument("--width", default="1024")
    p.add_argument("--height", default="768")
    p.add_argument("--builder", default="binned")
    p.add_argument("--models", default=None)
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--frames", type=int, default=1)
    p.add_argument("--meta", default=None, help="JSON file for what was rendered")
    p.add_argument("--heat", default=None, help=".npy file for the per-pixel heat map")
    a = p.parse_args(argv)
    from rtbench.core.errors import RtbenchError
    from rtbench.profile import render_frames

    try:
        info, heat = render_frames(a.scene, a.backend, a.width, a.height, a.builder, a.models,
                                   max(0, a.warmup), max(1, a.frames))
    except RtbenchError as e:
        print(f"profile_target: error: {e}", file=sys.stderr)
        return e.exit_code
    if a.meta:
        Path(a.meta).write_text(json.dumps(info, indent=2, default=str), encoding="utf-8")
    if a.heat and heat is not None:
        import numpy as np

        np.savez_compressed(a.heat, heat=np.asarray(heat, np.int32))  # small enough to commit
    print(f"profile_target: {info['backend']} {info['scene']} {info['width']}x{info['height']}: "
          f"{info['profiled_frames']} frame(s), {info['rays']} rays")
    return 0


if __name__ == "__main__":
    sys.exit(main())
