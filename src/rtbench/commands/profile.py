"""profile: Nsight Compute on a CUDA backend's frame kernels (thesis section 5.3), or only the
per-pixel BVH cost heat map of any backend that counts (--heatmap-only, CPU too)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from ..core import limits
from ..core.errors import RtbenchError
from ..core.limits import comma_list
from .core import JSON_HELP, SCENE_HELP, models_folder
from .output import emit


def _backends(s: str) -> list[str]:
    return comma_list(s, "--backend", none="--backend needs at least one backend name")


def _heatmap(args, backend, raw: Path, w, h):
    import numpy as np

    from ..profile import render_frames

    info, heat = render_frames(args.scene, backend, w, h, args.builder, args.models,
                               warmup=1, frames=1, profile=False)
    if heat is None:
        raise RtbenchError(f"backend '{backend}' does not count nodes and triangles: no heat map")
    raw.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(raw / "heat.npz", heat=np.asarray(heat, np.int32))
    (raw / "target.json").write_text(json.dumps(info, indent=2, default=str), encoding="utf-8")


def cmd_profile(args):
    from .. import profile as prof
    from ..core.camera import check_resolution

    out = Path(args.out)
    backends = _backends(args.backend)
    failed: list[str] = []
    if not args.reparse:
        w, h = check_resolution(args.width, args.height)
        if not args.heatmap_only:  # check everything before writing anything
            prof.find_ncu()
            for b in backends:
                prof.check_profilable(b)
        else:
            from rtbench import tracers

            from ..core import compiling

            compiling.watch("profile")  # the heat map's frame compiles on first use
            for b in backends:
                why = tracers.availability(b)
                if why is not None:
                    raise RtbenchError(f"backend '{b}' unavailable: {why}")
        out.mkdir(parents=True, exist_ok=True)
        for b in backends:  # one backend failing (say its kernel is broken) leaves the others
            raw = out / "raw" / b
            try:
                if args.heatmap_only:
                    _heatmap(args, b, raw, w, h)
                else:
                    prof.profile_backend(b, args.scene, w, h, raw, builder=args.builder, models=args.models,
                                         warmup=args.warmup, frames=args.frames, kernel_regex=args.kernel,
                                         clock_control=args.clock_control, section_set=args.set,
                                         launch_skip=args.launch_skip, launch_count=args.launch_count,
                                         timeout=args.timeout, keep_report=args.keep_report)
            except RtbenchError as e:
                if len(backends) == 1:
                    raise
                failed.append(f"{b}: {e}")
                print(f"rtbench: error: {b}: {e}", file=sys.stderr)
    elif not (out / "raw").is_dir():
        raise RtbenchError(f"{out}: no raw/ folder to re-parse")
    if len(failed) == len(backends):
        raise RtbenchError("no backend was profiled: " + "; ".join(failed))
    lines = list(prof.write_outputs(out))
    emit(args, {"out": str(out), "lines": lines, "failed": failed},
         "\n".join([*lines, f"profile written to {out}/ (summary.md, *.csv, *.png)"]))
    return 1 if failed else 0


def register(sub):
    p = sub.add_parser("profile", help="Nsight Compute profile of a CUDA backend's frame (thesis 5.3), heat maps")
    p.add_argument("--scene", default="cow", help=SCENE_HELP)
    p.add_argument("--backend", default="cuda-thesis", help="one or more backends, comma-separated")
    p.add_argument("--width", default="1024", help="image width in pixels")
    p.add_argument("--height", default="768", help="image height in pixels")
    p.add_argument("--models", type=models_folder, default=None,
                   help="folder holding the models (else $RTBENCH_MODELS, else the cache)")
    p.add_argument("--builder", default="binned",
                   help="BVH builder: binned or thesis (on the CPU), or one the backend builds on its GPU (cuda: lbvh, lbvh-treelet)")
    p.add_argument("--out", default="runs/profile", help="profile folder (default runs/profile)")
    p.add_argument("--frames", type=limits.arg("profile-frames"), default=1, help="frames profiled (default 1)")
    p.add_argument("--warmup", type=limits.arg("profile-warmup"), default=2, help="frames rendered before (default 2)")
    p.add_argument("--kernel", default=None, help="regex of kernel names to profile (default: all in the frame)")
    p.add_argument("--launch-skip", type=limits.arg("launch-skip"), default=None,
                   help="profile from the start and skip this many matching launches (default: profile the frame range)")
    p.add_argument("--launch-count", type=limits.arg("launch-count"), default=None, help="profile this many matching launches (default: all that match)")
    p.add_argument("--clock-control", default="none", choices=["none", "base"],
                   help="ncu clock control (default none: the GPU's own clocks, as in timed runs)")
    p.add_argument("--set", default="full", help="ncu section set (default full)")
    p.add_argument("--timeout", type=limits.arg("timeout"), default=540, help="seconds one ncu run may take (default 540)")
    p.add_argument("--keep-report", action="store_true",
                   help="keep ncu's binary report as raw/<backend>/profile.ncu-rep (for the GUI; large)")
    p.add_argument("--heatmap-only", action="store_true",
                   help="no ncu: render one frame and draw its BVH cost heat map (any backend that counts)")
    p.add_argument("--reparse", action="store_true", help="rebuild tables, plots and summary from DIR/raw/")
    p.add_argument("--json", action="store_true", help=JSON_HELP)
    p.set_defaults(func=cmd_profile)
