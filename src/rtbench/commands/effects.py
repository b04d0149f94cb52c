"""The effects options of `rtbench render` and `rtbench compare` (rtbench.core.effects)."""

from __future__ import annotations

import json
import statistics


# as rtbench.core.effects names them (a test keeps them equal): the help imports no numerical library
EFFECTS = ("shadows", "soft-shadows", "reflection", "refraction", "ao", "diffuse")
MATERIALS = ("diffuse", "mirror", "glass")


def add_effects_args(p):
    from ..core import limits

    g = p.add_argument_group("effects (chapter 2's, past hard shadows)")
    g.add_argument("--effects", default=None, metavar="LIST",
                   help=f"comma-separated: {','.join(EFFECTS)} (default shadows: today's frame)")
    g.add_argument("--spp", type=limits.arg("spp"), default=None, help="samples a pixel: soft shadows, AO, diffuse (default 4)")
    g.add_argument("--depth", type=limits.arg("depth"), default=None, help="reflection/refraction bounces (default 4)")
    g.add_argument("--material", default=None, metavar="MODEL[,FLOOR]",
                   help=f"of {'|'.join(MATERIALS)} (default: what the effects need to show)")
    g.add_argument("--seed", type=limits.arg("seed"), default=None, help="random-number seed (default 0)")


def settings_from(args):
    """The Settings asked for, or None when no effects option was given (today's frame)."""
    from ..core import effects

    given = {k: getattr(args, k, None) for k in ("effects", "spp", "depth", "material", "seed")}
    if all(v is None for v in given.values()):
        return None
    kw = {k: v for k, v in given.items() if v is not None}
    s = effects.settings(**kw)
    return None if s.is_default else s


def render(args, backend, prep, scene, cam, w, h, s):
    """render with effects: a warm-up, then the median of --frames frames; the PNG of the last."""
    from ..core import effects
    from ..core.imageio import save_png

    effects.render_frame(backend, prep, cam, w, h, s)  # warm-up (JIT, caches)
    ms = []  # every frame's time, only the last frame kept (issue 14.13: --frames N kept N images)
    for _ in range(args.frames):
        fr = None  # the previous frame freed before the next is made: one image alive at a time
        fr = effects.render_frame(backend, prep, cam, w, h, s)
        ms.append(fr["frame_ms"])
    save_png(args.out, fr["image"])
    ms.sort()
    med = statistics.median(ms)
    rays = sum(fr["rays"].values())
    by = ", ".join(f"{k} {v}" for k, v in fr["rays"].items() if v)
    from .output import emit

    emit(args, {"out": args.out, "scene": scene.name, "triangles": scene.n_triangles, "width": w, "height": h,
                "backend": backend.name, "effects": s.label(), "frames_ms": ms, "median_ms": med,
                "fps": 1e3 / med if med else 0.0, "rays": rays, "rays_by_type": fr["rays"],
                "mrays_per_s": rays / med / 1e3 if med else 0.0},
         f"{args.out}: {scene.name} ({scene.n_triangles} triangles) {w}x{h} on {backend.name}, {s.label()}: "
         f"{med:.2f} ms/frame (median of {len(ms)}: {ms[0]:.2f}-{ms[-1]:.2f}), {1e3 / med if med else 0:.1f} FPS, "
         f"{rays} rays ({by}), {rays / med / 1e3 if med else 0:.1f} M rays/s")
    return 0


def compare(args, backend, reference, scene, w, h, s, bvh):
    from ..core.compare import compare_effects, format_effects_report
    from ..core.errors import AgreementError

    res = compare_effects(backend, reference, scene, w, h, s, bvh=bvh)
    print(json.dumps(res, indent=2) if args.json else format_effects_report(res))
    if not res["passed"]:
        raise AgreementError(f"{backend.name} disagrees with {reference.name}: " + "; ".join(res["failures"]))
    return 0
