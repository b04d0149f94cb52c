"""backends, render, compare, fetch-models."""

from __future__ import annotations

import argparse
import json
import statistics

from ..core import limits
from ..core.errors import AgreementError, RtbenchError
from ..tracers import REFERENCE
from .output import emit

SCENE_HELP = ("plane:N, sphere, a model name, grid:MODEL:NxM, soup:N or a mesh file (.obj .ply .stl .glb .gltf .off), "
              "each with an optional +floor (the grammar: rtbench --help)")
JSON_HELP = "print the result as JSON instead of text"
BACKEND_HELP = "the backend that renders (rtbench backends lists them and whether they run here)"


class BadValue(RtbenchError, argparse.ArgumentTypeError):
    """A bad command-line value: argparse reports it as a usage error (not a traceback) when
    raised from a ``type=`` function; library callers can still catch it as RtbenchError."""


def positive_int(s):
    try:
        v = int(s)
    except (TypeError, ValueError):
        raise BadValue(f"expected a whole number, got '{s}'") from None
    if v <= 0:
        raise BadValue(f"expected a positive number, got {v}")
    return v


def models_folder(s):
    """--models: a folder that exists (a typo is one line here, not a model 'not found' per cell)."""
    from pathlib import Path

    if not Path(s).is_dir():
        raise BadValue(f"no such folder: '{s}'")
    return s


def add_scene_args(p, backend_default="numba"):
    p.add_argument("--scene", required=True, help=SCENE_HELP)
    p.add_argument("--backend", default=backend_default, help=BACKEND_HELP)
    p.add_argument("--width", default="640", help="image width in pixels")
    p.add_argument("--height", default="480", help="image height in pixels")
    p.add_argument("--models", type=models_folder, default=None,
                   help="folder holding the models (else $RTBENCH_MODELS, else the cache)")
    p.add_argument("--builder", default="binned",
                   help="BVH builder: binned or thesis (on the CPU), or one the backend builds on its GPU (cuda: lbvh, lbvh-treelet)")


def add_gpus_arg(p) -> None:
    """``--gpus N|all`` of the verbs that render (rtbench.multigpu splits the frame)."""
    p.add_argument("--gpus", default=None, metavar="N|all",
                   help="split each frame across N GPUs (or all), for the backends that can (the CUDA ones; "
                        "default: one device)")
    p.add_argument("--bands-per-gpu", type=limits.arg("bands-per-gpu"), default=1, help="row bands per GPU (finer = better balance)")
    p.add_argument("--balance", default="static", choices=("static", "adaptive"),  # multigpu.BALANCE
                   help="bands of equal height, or of equal cost from the previous frame's times")


def host_bvh(backend, scene, builder: str):
    """rtbench's BVH for ``backend``, built on the host; None where the backend builds its own
    (Embree, OptiX, Warp) or builds ``builder`` on its GPU (cuda's lbvh, issue 18)."""
    from ..core.bvh import build

    return None if backend.own_bvh or builder in backend.device_builders else build(scene, builder)


def cmd_backends(args):
    from rtbench import tracers
    rows = []
    for name in tracers.names():
        why = tracers.availability(name)
        info = {}
        if why is None:
            try:
                b = tracers.get(name, warm=False)  # described, not traced with: no warm-up
                info = b.describe()
                b.close()
            except RtbenchError as e:
                why = str(e)
        rows.append({"backend": name, "available": why is None, "why": why, **info,
                     "declares": tracers.contract(name)})
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        for r in rows:
            extra = ", ".join(f"{k} {v}" for k, v in r.items() if k not in ("backend", "available", "why", "declares"))
            state = f"available ({extra})" if r["available"] else f"unavailable: {r['why']}"
            print(f"{r['backend']:<12} {state}")
    return 0


def _setup(args):
    from rtbench import tracers
    from ..core.camera import check_resolution
    from ..core.scenes import load_scene

    w, h = check_resolution(args.width, args.height)
    backend = tracers.get(args.backend)
    scene = load_scene(args.scene, args.models).materialize()  # loading, not the first frame
    return backend, scene, w, h


def cmd_render(args):
    from ..core.camera import frame
    from ..core.imageio import save_png

    from . import effects as effects_cli

    fx = effects_cli.settings_from(args)  # checked before anything loads
    if fx is not None and (getattr(args, "gpus", None) or getattr(args, "refine", None)):
        raise RtbenchError("--effects renders on one device, without --refine (--gpus and --refine are today's frame)")
    from ..core.imageio import check_out

    check_out(args.out)  # a bad --out is refused before the scene loads, not after the frames
    if getattr(args, "gpus", None):
        return _render_split(args)
    from ..core import compiling

    compiling.watch("render --effects" if fx is not None else "render --refine" if args.refine else "render")
    backend, scene, w, h = _setup(args)
    prep = backend.prepare(scene, bvh=host_bvh(backend, scene, args.builder), builder=args.builder)
    cam = frame(scene, w, h)
    if fx is not None:
        return effects_cli.render(args, backend, prep, scene, cam, w, h, fx)
    if getattr(args, "refine", None):
        return _render_refined(args, backend, prep, scene, cam, w, h)
    backend.render(prep, cam, w, h)  # warm-up (JIT, caches)
    ms = []  # each frame's time; only the last frame's image is kept (--frames 1700 kept them all)
    for _ in range(args.frames):
        fr = None  # the previous frame's buffers go before the next is made
        fr = backend.render(prep, cam, w, h)
        ms.append(fr.timings.get("frame_ms", 0.0))
    save_png(args.out, fr.image)
    ms.sort()
    med = statistics.median(ms)
    spread = f" (median of {len(ms)}: {ms[0]:.2f}-{ms[-1]:.2f})" if len(ms) > 1 else ""
    rate = f", {fr.rays / med / 1e3:.1f} M rays/s" if med else ""
    emit(args, {"out": args.out, "scene": scene.name, "triangles": scene.n_triangles, "width": w, "height": h,
                "backend": backend.name, "frames_ms": ms, "median_ms": med, "fps": 1e3 / med if med else 0.0,
                "rays": fr.rays, "mrays_per_s": fr.rays / med / 1e3 if med else 0.0},
         f"{args.out}: {scene.name} ({scene.n_triangles} triangles) {w}x{h} on {backend.name}: "
         f"{med:.2f} ms/frame{spread}, {1e3 / med if med else 0:.1f} FPS, {fr.rays} rays{rate}")
    return 0




def _render_refined(args, backend, prep, scene, cam, w, h):
    """render --refine STEP: coarse to fine (rtbench.core.refine), beside the same pipeline's full frame."""
    from ..core import refine
    from ..core.imageio import save_png

    refine.render_refined(backend, prep, cam, w, h, args.refine)  # warm-up (JIT, caches)
    (row,) = refine.compare_refined(backend, prep, cam, w, h, steps=(args.refine,), repeats=3)
    save_png(args.out, refine.render_refined(backend, prep, cam, w, h, args.refine)["image"])
    emit(args, {"out": args.out, "scene": scene.name, "width": w, "height": h, "backend": backend.name,
                "refine": args.refine, **row},
         f"{args.out}: {scene.name} {w}x{h} on {backend.name}, coarse to fine every {args.refine} pixels: "
         f"{row['primary_rays'] + row['shadow_rays']} rays ({100 * row['ray_fraction']:.1f}% of the full frame's), "
         f"{row['ms']:.2f} ms against {row['full_ms']:.2f} ms ({refine.TIMING_NAMES[row['timing']]}, x{row['speedup']:.2f}), "
         f"PSNR {row['psnr_db']:.1f} dB against the full frame")
    return 0


def _render_split(args):
    """render --gpus N|all: the frame split across GPUs (rtbench.multigpu)."""
    from .. import multigpu
    from ..core.camera import check_resolution, frame
    from ..core.imageio import save_png
    from ..core.scenes import load_scene

    w, h = check_resolution(args.width, args.height)
    n = multigpu.resolve(args.backend, args.gpus)
    scene = load_scene(args.scene, args.models).materialize()  # loading, not the first frame
    cam = frame(scene, w, h)
    with multigpu.SplitRenderer(args.backend, scene, n, builder=args.builder,
                                bands_per_device=args.bands_per_gpu, balance=args.balance) as r:
        r.render(cam, w, h)  # warm-up (JIT, module load on every GPU)
        times = []  # only the last frame's image is kept
        for _ in range(args.frames):
            fr = None
            fr = r.render(cam, w, h)
            times.append(fr.timings["frame_ms"])
    save_png(args.out, fr.image)
    ms = statistics.median(times)
    per = ", ".join(f"GPU {d['device']} {d.get('frame_ms', 0.0):.2f} ms" for d in fr.devices)
    emit(args, {"out": args.out, "scene": scene.name, "triangles": scene.n_triangles, "width": w, "height": h,
                "backend": args.backend, "gpus": n, "frames_ms": sorted(times), "median_ms": ms,
                "fps": 1e3 / ms if ms else 0.0, "rays": fr.rays, "devices": fr.devices},
         f"{args.out}: {scene.name} ({scene.n_triangles} triangles) {w}x{h} on {args.backend} x{n} GPUs: "
         f"{ms:.2f} ms/frame (median of {len(times)}), {1e3 / ms if ms else 0:.1f} FPS, {fr.rays} rays; "
         f"last frame: {per}")
    return 0


def cmd_compare(args):
    from rtbench import tracers
    from ..core.bvh import build
    from ..core.compare import compare

    from . import effects as effects_cli

    from ..core import compiling

    fx = effects_cli.settings_from(args)
    compiling.watch("compare")
    backend, scene, w, h = _setup(args)
    reference = tracers.get(_reference(args))
    if fx is not None:
        return effects_cli.compare(args, backend, reference, scene, w, h, fx,
                                   None if backend.own_bvh else build(scene, args.builder))
    res = compare(backend, reference, scene, w, h, builder=args.builder, bvh=host_bvh(backend, scene, args.builder))
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        from ..core.compare import format_report

        print(format_report(res))
    if not res["passed"]:
        raise AgreementError(f"{backend.name} disagrees with {reference.name}: " + "; ".join(res["failures"]))
    return 0


def _reference(args) -> str:
    """--reference, else Embree; where Embree cannot run (no embreex wheel for this platform) a
    backend is checked against numba, rtbench's own CPU tracer, and the line says so."""
    import sys

    from rtbench import tracers

    if args.reference is not None:
        return args.reference
    why = tracers.availability(REFERENCE)
    if why is None:
        return REFERENCE
    fallback = tracers.FALLBACK_REFERENCE
    if args.backend == fallback or tracers.availability(fallback) is not None:
        raise RtbenchError(f"the reference backend '{REFERENCE}' is unavailable here ({why}); "
                           "name another with --reference")
    print(f"rtbench compare: note: '{REFERENCE}' is unavailable here ({why.split(';')[0]}); "
          f"checking against {fallback} instead", file=sys.stderr)
    return fallback


def cmd_fetch(args):
    from pathlib import Path

    from ..core.scenes import models

    dirs = [Path(args.dest)] if args.dest else models.search_dirs()
    before = {d / f for d in dirs for f in models.PINS if (d / f).is_file()}
    paths = models.fetch_models(args.dest, args.names or None)
    rows = [{"path": str(p), "downloaded": p not in before} for p in paths]
    got = sum(r["downloaded"] for r in rows)
    lines = [f"{r['path']} ({'downloaded' if r['downloaded'] else 'already there'})" for r in rows]
    lines.append(f"{got} of {len(rows)} models downloaded" if got else
                 f"nothing downloaded: all {len(rows)} models are already here")
    emit(args, {"models": rows, "downloaded": got}, "\n".join(lines))
    return 0


def register(sub):
    p = sub.add_parser("backends", help="list backends and whether they can run here")
    p.add_argument("--json", action="store_true", help=JSON_HELP)
    p.set_defaults(func=cmd_backends)

    p = sub.add_parser("render", help="render one frame to a PNG")
    add_scene_args(p)
    add_gpus_arg(p)
    from .effects import add_effects_args

    add_effects_args(p)
    p.add_argument("--refine", type=limits.arg("refine"), default=None, metavar="STEP",
                   help="coarse to fine: trace every STEP-th pixel, then only the cells that differ "
                        "(chapter 6; default: every pixel)")
    p.add_argument("--frames", type=limits.arg("frames"), default=5,
                   help="frames timed after one warm-up frame; their median is printed (default 5)")
    p.add_argument("--out", required=True, help="the PNG written (the last timed frame)")
    p.add_argument("--json", action="store_true", help=JSON_HELP)
    p.set_defaults(func=cmd_render)

    p = sub.add_parser("compare", help="check a backend against a reference (Embree)")
    add_scene_args(p)
    p.add_argument("--reference", default=None,
                   help=f"the backend checked against (default {REFERENCE}; where it cannot run, numba)")
    p.add_argument("--json", action="store_true", help=JSON_HELP)
    from .effects import add_effects_args

    add_effects_args(p)
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("fetch-models", help="download the pinned test models into the cache",
                       description="Download the pinned test models (checked against their SHA-256) into the "
                                   "cache. A model already found with its pin (--dest, else $RTBENCH_MODELS and "
                                   "the cache) is kept where it is. Offline: copy the .obj files into a folder "
                                   "and set RTBENCH_MODELS to it (or pass --models to each verb).")
    p.add_argument("--dest", default=None, help="folder (default: the user cache, $XDG_CACHE_HOME/rtbench/models)")
    p.add_argument("names", nargs="*", help="models to fetch (default: all)")
    p.add_argument("--json", action="store_true", help=JSON_HELP)
    p.set_defaults(func=cmd_fetch)
