"""Agreement of a backend with a reference (Embree): hits, triangles, t, shadows, image, speed."""

from __future__ import annotations

import math

import numpy as np

from . import shading
from .camera import frame

THRESHOLDS = {
    "hit_agreement": 0.9999,
    "t_rel_err_p99": 1e-4,
    "shadow_agreement": 0.999,
}
PSNR_MIN_DB = 40.0


def agreement(ref_hits, hits) -> dict:
    rh, bh = ref_hits.tri >= 0, hits.tri >= 0
    both = rh & bh
    rel = np.abs(hits.t[both].astype(np.float64) - ref_hits.t[both]) / np.maximum(ref_hits.t[both], 1e-30)
    return {
        "rays": int(len(rh)),
        "hit_agreement": float((rh == bh).mean()),
        "triangle_agreement": float((ref_hits.tri[both] == hits.tri[both]).mean()) if both.any() else 1.0,
        "t_rel_err_p50": float(np.percentile(rel, 50)) if both.any() else 0.0,
        "t_rel_err_p99": float(np.percentile(rel, 99)) if both.any() else 0.0,
        "t_rel_err_max": float(rel.max()) if both.any() else 0.0,
        "ref_hit_fraction": float(rh.mean()),
    }


def _rays_per_s(n, ms):
    return float(n / (ms / 1e3)) if ms > 0 else None


def compare(backend, reference, scene, width: int, height: int, bvh=None, repeats: int = 3,
            builder: str = "binned") -> dict:
    """Trace the same primary and shadow rays with both; render with both; compare everything.
    Shadow rays are made once, from the reference's hits, so both answer the same queries.
    ``builder``: what the backend builds when given no BVH (cuda's lbvh on its GPU)."""
    cam = frame(scene, width, height)
    o, d = cam.rays(width, height)
    pr = reference.prepare(scene)
    pb = backend.prepare(scene, bvh=bvh, builder=builder)
    ref_h = reference.trace(pr, o, d)
    h = backend.trace(pb, o, d)
    out = {"backend": backend.name, "reference": reference.name, "scene": scene.name,
           "triangles": scene.n_triangles, "width": width, "height": height}
    out.update(agreement(ref_h, h))
    idx, so, sd, st, _ = shading.shadow_rays(scene.triangles, cam.light, scene.ray_epsilon, o, d, ref_h.t, ref_h.tri)
    occ_r = reference.occluded(pr, so, sd, st)
    occ_b = backend.occluded(pb, so, sd, st)
    out["shadow_rays"] = int(len(so))
    out["shadow_agreement"] = float((occ_r == occ_b).mean()) if len(so) else 1.0
    img_r = reference.render(pr, cam, width, height).image
    img_b = backend.render(pb, cam, width, height).image
    p = shading.psnr(img_r, img_b)
    out["image_psnr_db"] = p if math.isfinite(p) else None  # None: identical images
    out["image_identical"] = not math.isfinite(p)
    # Speed of the primary-ray trace, best of a few repeats (both already warm).
    out[f"{reference.name}_rays_per_s"] = _rays_per_s(len(o), min(reference.trace(pr, o, d).trace_ms for _ in range(repeats)))
    out[f"{backend.name}_rays_per_s"] = _rays_per_s(len(o), min(backend.trace(pb, o, d).trace_ms for _ in range(repeats)))
    out["reference_rays_per_s"] = out[f"{reference.name}_rays_per_s"]
    out["backend_rays_per_s"] = out[f"{backend.name}_rays_per_s"]
    out["failures"] = failures(out)
    out["passed"] = not out["failures"]
    return out


def _hit_failures(row: dict, prefix: str = "") -> list[str]:
    """The closest-hit measures of ``row`` against THRESHOLDS (one rule for frames and ray types)."""
    bad = []
    if row["hit_agreement"] < THRESHOLDS["hit_agreement"]:
        bad.append(f"{prefix}hit_agreement {row['hit_agreement']:.6f} < {THRESHOLDS['hit_agreement']}")
    if row["t_rel_err_p99"] > THRESHOLDS["t_rel_err_p99"]:
        bad.append(f"{prefix}t_rel_err_p99 {row['t_rel_err_p99']:.3g} > {THRESHOLDS['t_rel_err_p99']}")
    return bad


def _psnr_failures(res: dict, psnr_min: float) -> list[str]:
    if res.get("image_psnr_db") is not None and res["image_psnr_db"] < psnr_min:
        return [f"image_psnr_db {res['image_psnr_db']:.2f} < {psnr_min}"]
    return []


def failures(res: dict, psnr_min: float = PSNR_MIN_DB) -> list[str]:
    bad = _hit_failures(res)
    if res["shadow_agreement"] < THRESHOLDS["shadow_agreement"]:
        bad.append(f"shadow_agreement {res['shadow_agreement']:.6f} < {THRESHOLDS['shadow_agreement']}")
    return bad + _psnr_failures(res, psnr_min)


def format_report(res: dict, psnr_min: float = PSNR_MIN_DB) -> str:
    """compare()'s result for a person: each measure beside its threshold, then the verdict."""
    b, r = res["backend"], res["reference"]
    lines = [f"{b} against {r}: {res['scene']} ({res['triangles']} triangles) {res['width']}x{res['height']}, "
             f"{res['rays']} primary and {res['shadow_rays']} shadow rays"]

    def row(name, value, bound=None, ok=None):
        verdict = "" if ok is None else ("  ok" if ok else "  FAILED")
        lines.append(f"  {name:<20} {value:>12}  {bound or '':<12}{verdict}".rstrip())

    t = THRESHOLDS
    row("hit agreement", f"{res['hit_agreement']:.6f}", f">= {t['hit_agreement']}",
        res["hit_agreement"] >= t["hit_agreement"])
    row("triangle agreement", f"{res['triangle_agreement']:.6f}")
    row("t rel. error p50", f"{res['t_rel_err_p50']:.3g}")
    row("t rel. error p99", f"{res['t_rel_err_p99']:.3g}", f"<= {t['t_rel_err_p99']:g}",
        res["t_rel_err_p99"] <= t["t_rel_err_p99"])
    row("t rel. error max", f"{res['t_rel_err_max']:.3g}")
    row("shadow agreement", f"{res['shadow_agreement']:.6f}", f">= {t['shadow_agreement']}",
        res["shadow_agreement"] >= t["shadow_agreement"])
    p = res.get("image_psnr_db")
    row("image PSNR", "identical" if p is None else f"{p:.2f} dB", f">= {psnr_min:g} dB", p is None or p >= psnr_min)
    rb, rr = res.get("backend_rays_per_s"), res.get("reference_rays_per_s")
    if rb and rr:
        lines.append(f"  primary rays/s       {b} {rb / 1e6:.1f} M, {r} {rr / 1e6:.1f} M ({b} {rb / rr:.2f}x {r}; "
                     "best of 3 traces each)")
    lines.append("passed" if res["passed"] else "FAILED: " + "; ".join(res["failures"]))
    return "\n".join(lines)



# ---- effects (rtbench.core.effects): every ray type on its own, then the image ----

EFFECTS_PSNR_MIN_DB = 50.0
OCCLUSION_MIN = THRESHOLDS["shadow_agreement"]


def _grouped(records):
    """The reference's ray sets by ray type, each type's bounces concatenated in order."""
    out = {}
    for r in records:
        out.setdefault(r.type, []).append(r)
    cat = np.concatenate
    return {k: {"o": cat([r.o for r in v]), "d": cat([r.d for r in v]),
                "tmax": None if v[0].tmax is None else cat([r.tmax for r in v]),
                "t": None if v[0].t is None else cat([r.t for r in v]),
                "tri": None if v[0].tri is None else cat([r.tri for r in v]),
                "occluded": None if v[0].occluded is None else cat([r.occluded for r in v]),
                "bounces": sorted({r.bounce for r in v})}
            for k, v in out.items()}


def compare_effects(backend, reference, scene, width: int, height: int, settings, bvh=None) -> dict:
    """The effects frame of ``settings`` on both. Each ray type's rays, as the reference's
    frame made them, traced by the backend against the reference's answers (closest-hit types:
    hit agreement and t; occlusion types: occlusion agreement), with both one's rays/s on them;
    then the backend's own frame's image against the reference's (PSNR)."""
    from . import effects

    cam = frame(scene, width, height)
    pr = reference.prepare(scene)
    pb = backend.prepare(scene, bvh=bvh)
    ref = effects.render_frame(reference, pr, cam, width, height, settings, record=True)
    mine = effects.render_frame(backend, pb, cam, width, height, settings)
    ob, orf = effects.HostOps(backend, pb), effects.HostOps(reference, pr)
    per = {}
    for kind, g in _grouped(ref["records"]).items():
        n = len(g["o"])
        row = {"rays": int(n), "bounces": g["bounces"]}
        if kind in effects.ANY_HIT_TYPES:
            occ, ms = ob.occluded(g["o"], g["d"], g["tmax"])
            _, ms_r = orf.occluded(g["o"], g["d"], g["tmax"])
            row["occlusion_agreement"] = float((occ == g["occluded"]).mean()) if n else 1.0
            row["ref_occluded_fraction"] = float(g["occluded"].mean()) if n else 0.0
        else:
            from types import SimpleNamespace

            t, tri, ms = ob.trace(g["o"], g["d"], g["tmax"])
            _, _, ms_r = orf.trace(g["o"], g["d"], g["tmax"])
            row.update(agreement(SimpleNamespace(t=g["t"], tri=g["tri"]), SimpleNamespace(t=t, tri=tri)))
            row["rays"] = int(n)
        row["backend_rays_per_s"] = _rays_per_s(n, ms)
        row["reference_rays_per_s"] = _rays_per_s(n, ms_r)
        per[kind] = row
    p = shading.psnr(ref["image"], mine["image"])
    out = {"backend": backend.name, "reference": reference.name, "scene": scene.name,
           "triangles": scene.n_triangles, "width": width, "height": height,
           "effects": sorted(settings.effects, key=effects.EFFECTS.index), "spp": settings.spp,
           "depth": settings.depth, "material": settings.material, "floor_material": settings.floor_material,
           "seed": settings.seed, "per_ray_type": per,
           "rays": int(sum(ref["rays"].values())), "image_psnr_db": p if math.isfinite(p) else None,
           "image_identical": not math.isfinite(p), "reference_frame_ms": ref["frame_ms"],
           "backend_frame_ms": mine["frame_ms"]}
    out["failures"] = effects_failures(out)
    out["passed"] = not out["failures"]
    return out


def effects_failures(res: dict, psnr_min: float = EFFECTS_PSNR_MIN_DB) -> list[str]:
    bad = []
    for kind, row in res["per_ray_type"].items():
        if "occlusion_agreement" in row:
            if row["occlusion_agreement"] < OCCLUSION_MIN:
                bad.append(f"{kind} occlusion_agreement {row['occlusion_agreement']:.6f} < {OCCLUSION_MIN}")
            continue
        bad += _hit_failures(row, f"{kind} ")
    return bad + _psnr_failures(res, psnr_min)


def format_effects_report(res: dict, psnr_min: float = EFFECTS_PSNR_MIN_DB) -> str:
    """compare_effects()'s result for a person: a line per ray type, the image, the verdict."""
    b, r = res["backend"], res["reference"]
    lines = [f"{b} against {r}: {res['scene']} ({res['triangles']} triangles) {res['width']}x{res['height']}, "
             f"effects {','.join(res['effects'])}, spp {res['spp']}, depth {res['depth']}, "
             f"material {res['material']},{res['floor_material']}, seed {res['seed']}: {res['rays']} rays"]
    t = THRESHOLDS
    lines.append(f"  {'ray type':<12} {'rays':>9}  {'agreement':>20}  {'t rel. err p99':>18}  "
                 f"{b + ' Mrays/s':>14} {r + ' Mrays/s':>14}")
    for kind, row in res["per_ray_type"].items():
        if "occlusion_agreement" in row:
            ok = row["occlusion_agreement"] >= OCCLUSION_MIN
            agr = f"occl. {row['occlusion_agreement']:.6f}"
            terr = ""
        else:
            ok = row["hit_agreement"] >= t["hit_agreement"] and row["t_rel_err_p99"] <= t["t_rel_err_p99"]
            agr = f"hit {row['hit_agreement']:.6f}"
            terr = f"{row['t_rel_err_p99']:.3g}"
        rb = row.get("backend_rays_per_s") or 0.0
        rr = row.get("reference_rays_per_s") or 0.0
        lines.append(f"  {kind:<12} {row['rays']:>9}  {agr:>20}  {terr:>18}  {rb / 1e6:>14.1f} {rr / 1e6:>14.1f}"
                     f"  {'ok' if ok else 'FAILED'}")
    lines.append(f"  (bounds: hit >= {t['hit_agreement']}, t p99 <= {t['t_rel_err_p99']:g}, occlusion >= {OCCLUSION_MIN})")
    p = res.get("image_psnr_db")
    lines.append(f"  image PSNR {'identical' if p is None else f'{p:.2f} dB'} (>= {psnr_min:g} dB)"
                 f"  {'ok' if p is None or p >= psnr_min else 'FAILED'}")
    lines.append("passed" if res["passed"] else "FAILED: " + "; ".join(res["failures"]))
    return "\n".join(lines)
