"""The small program Nsight Compute launches: prepare a scene, warm up, render the profiled frames.

    python -m rtbench.profile.target --scene cow --backend cuda-thesis --width 1024 --height 768 \
        --meta target.json --heat heat.npz

Only the frames between cudaProfilerStart and cudaProfilerStop are profiled (ncu runs with
``--profile-from-start off``), so build, upload, JIT and warm-up kernels stay out of the report
without guessing launch counts. Writes a JSON of what was rendered (rays and counters of the
profiled frames, the unprofiled warm-up timings, device facts, what the backend's layout reads)
and the per-pixel heat map. A module of the package, so an installed rtbench can profile.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from ..core.errors import RtbenchError
from .ncu import ERROR_PREFIX


def _profiler(on: bool) -> bool:
    """cudaProfilerStart/Stop; False when this backend has no CUDA (a CPU backend)."""
    try:
        import cupy
    except ImportError:
        return False
    try:
        cupy.cuda.runtime.deviceSynchronize()
    except Exception:  # no GPU: nothing to profile
        return False
    name = "Start" if on else "Stop"
    try:
        getattr(cupy.cuda.runtime, f"profiler{name}")()
        return True
    except Exception:
        pass
    try:  # the driver API's twin, which ncu watches as well
        import ctypes

        return ctypes.CDLL("libcuda.so.1")[f"cuProfiler{name}"]() == 0
    except Exception:
        return False


def _effects_frame(backend, settings):
    """render(prep, cam, w, h) of an effects frame (rtbench.core.effects.render_frame: the
    backend's device pipeline where it has one, cuda's megakernel by default), as a Frame: its
    rays by type are its counters, no heat map."""
    from rtbench.core import effects
    from rtbench.tracers.base import Frame

    def render(prep, cam, w, h):
        out = effects.render_frame(backend, prep, cam, w, h, settings)
        rays = {f"{k}_rays": int(v) for k, v in out["rays"].items()}
        return Frame(out["image"], rays=sum(rays.values()), timings={"frame_ms": out["frame_ms"]}, counters=rays)

    return render


def render_frames(scene_name, backend_name, width, height, builder="binned", models=None,
                  warmup=2, frames=1, profile=True, effects=None, label=None):
    """Renders warm-up then profiled frames; returns (info dict, heat array or None).
    ``effects``: an rtbench.core.effects.Settings, or None for today's frame (backend.render)."""
    import numpy as np

    from rtbench import tracers
    from rtbench.core.bvh import build
    from rtbench.core.camera import check_resolution, frame
    from rtbench.core.scenes import load_scene

    w, h = check_resolution(width, height)
    backend = tracers.get(backend_name)
    scene = load_scene(scene_name, models)
    # a builder the backend runs on its own device (cuda's lbvh, lbvh-treelet) builds there (issue 18)
    bvh = None if backend.own_bvh or builder in backend.device_builders else build(scene, builder)
    prep = backend.prepare(scene, bvh=bvh, builder=builder)
    cam = frame(scene, w, h)
    render = backend.render if effects is None else _effects_frame(backend, effects)
    warm_ms = []
    counted = None
    for _ in range(max(1, warmup)):  # the last warm-up frame counts nodes and triangles
        counted = render(prep, cam, w, h)
        warm_ms.append(counted.timings.get("frame_ms"))
    # Profile the timed kernel alone: a backend that counts in a second launch (``counts_switch``)
    # skips it in the profiled frames; the counts of this same frame come from the warm-up above.
    had_count = backend.set_options(count=False)
    profiled = _profiler(True) if profile else False
    t0 = time.perf_counter()
    fr = None
    rays = 0
    for _ in range(frames):
        fr = render(prep, cam, w, h)
        rays += fr.rays
    wall_ms = (time.perf_counter() - t0) * 1e3
    if profiled:
        _profiler(False)
    backend.set_options(**had_count)
    counters = {k: int(v) * frames for k, v in counted.counters.items()}
    info = {
        "scene": scene.name, "triangles": int(scene.n_triangles), "backend": backend.name,
        "backend_kind": backend.kind, "width": w, "height": h, "builder": builder,
        "frame": label or f"{backend.name} {scene.name} {w}x{h}" + ("" if effects is None else f" {effects.label()}"),
        "effects": None if effects is None else effects.label(),
        "warmup_frames": warmup, "profiled_frames": frames, "rays": int(rays), "counters": counters,
        "warmup_frame_ms": warm_ms, "profiled_wall_ms": wall_ms, "profiler_range": profiled,
        "counting_launch_skipped": bool(had_count),
        "bvh_stats": {k: (v if isinstance(v, (int, float, str)) else str(v))
                      for k, v in (prep.bvh_stats or {}).items()},
        "describe": backend.describe(),
        "memory_note": backend.memory_note,
    }
    if backend.kind == "gpu":
        try:
            from rtbench.tracers.cuda import device_info

            info["device"] = device_info()
            import cupy  # the L2 size: where a BVH stops fitting the cache (rtbench.profile.membound)

            info["device"]["l2_bytes"] = int(cupy.cuda.runtime.getDeviceProperties(cupy.cuda.Device().id)["l2CacheSize"])
        except Exception as e:  # the frames rendered, so the device facts are a nice-to-have
            info["device_error"] = str(e).splitlines()[0]
        try:
            attrs = backend.kernel_attributes()
            if attrs:
                info["kernel_attributes"] = attrs
        except Exception as e:
            info["kernel_attributes_error"] = str(e).splitlines()[0]
    heat = None if getattr(counted, "heat", None) is None else np.asarray(counted.heat)
    backend.close()
    return info, heat


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m rtbench.profile.target", description=__doc__.splitlines()[0])
    p.add_argument("--scene", required=True)
    p.add_argument("--backend", required=True)
    p.add_argument("--width", default="1024")
    p.add_argument("--height", default="768")
    p.add_argument("--builder", default="binned")
    p.add_argument("--models", default=None)
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--frames", type=int, default=1)
    p.add_argument("--meta", default=None, help="JSON file for what was rendered")
    p.add_argument("--heat", default=None, help=".npz file for the per-pixel heat map")
    p.add_argument("--effects", default=None, help="an effects frame (rtbench.core.effects: e.g. ao or "
                   "reflection,refraction,shadows) instead of today's")
    p.add_argument("--spp", type=int, default=4)
    p.add_argument("--depth", type=int, default=4)
    p.add_argument("--material", default=None, help="MODEL or MODEL,FLOOR (default: chosen by the effects)")
    p.add_argument("--label", default=None, help="the frame's name in the tables")
    a = p.parse_args(argv)
    try:
        fx = None
        if a.effects:
            from rtbench.core import effects

            fx = effects.settings(a.effects, spp=a.spp, depth=a.depth, material=a.material)
        info, heat = render_frames(a.scene, a.backend, a.width, a.height, a.builder, a.models,
                                   max(0, a.warmup), max(1, a.frames), effects=fx, label=a.label)
    except RtbenchError as e:
        print(f"{ERROR_PREFIX}{e}", file=sys.stderr)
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
