"""The race on the GPU machine: traversal engines on identical rays, by ray type.

  python benchmarks/gpu_race.py [--repeats N] [--warmup N] [--quick] [--skip-tests]

Steps, each writing $OUT/gpu_race.json (OUT defaults to ./out) when it ends, so a call cut short
keeps what finished:

  tests     the GPU tests of device tracing (pytest -m gpu: tests/test_race.py, the device-trace
            and device-set tests of tests/test_cuda_effects.py)
  builders  each Warp BVH constructor once: build ms, and the GPU ms of cow 1024x768's primary
            rays and their shadow rays traced in place; the best (least primary + shadow ms) is
            the one the race uses ("best_warp_builder")
  race      per case (below), the device pipeline's frame (cupy, traced by `cuda`) makes the ray
            sets; Embree answers them on the host (the check); each backend traces each set in
            place (trace_device / occluded_device): GPU ms (median of N after warm-up, min, max),
            the whole call's ms, Grays/s, agreement with Embree; each backend's whole device-
            pipeline frame (the same cupy code for all); `cuda`'s megakernel frame beside
  targets   cuda's Grays/s over each peer's on the target ray types, against the targets

A backend that cannot run here is recorded with its reason, and the rest go on.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
import traceback
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT / "src") not in sys.path:
    sys.path.insert(0, str(ROOT / "src"))

import numpy as np  # noqa: E402

# name -> (scene, width, height, effects case of rtbench.kinds.effects.CASES)
CASES = {
    "ao": ("stanford-bunny+floor", 1920, 1080, "ao"),
    "diffuse": ("stanford-bunny+floor", 1920, 1080, "diffuse"),
    "glass-on-mirror": ("cow+floor", 1024, 768, "glass-on-mirror"),
    "shadows": ("cow", 1024, 768, "shadows"),  # primary and shadow rays
}
# (case, ray types taken together, peer, target of cuda's Grays/s over the peer's)
TARGETS = [("ao", ("ao",), "optix", 4.0), ("ao", ("ao",), "warp", 4.0), ("diffuse", ("diffuse",), "optix", 4.0),
           ("glass-on-mirror", ("reflection", "refraction"), "optix", 3.0)]
BACKENDS = ("cuda", "warp", "optix")
TESTS = ["tests/test_race.py", "tests/test_cuda_effects.py", "-m", "gpu", "-k",
         "device_trace or device_sets or trace_device"]


class Log:
    """The JSON written after every step (atomically)."""

    def __init__(self, out: Path):
        self.path = out / "gpu_race.json"
        out.mkdir(parents=True, exist_ok=True)
        self.data = {"started": time.strftime("%Y-%m-%d %H:%M:%S"), "steps": {}}

    def step(self, name, value):
        self.data["steps"][name] = value
        self.write()

    def write(self):
        tmp = self.path.with_suffix(".tmp")
        tmp.write_text(json.dumps(self.data, indent=1, default=_json), encoding="utf-8")
        tmp.replace(self.path)


def _json(x):
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.floating,)):
        return float(x)
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)


def why(e: BaseException) -> str:
    return f"{type(e).__name__}: {str(e).splitlines()[0][:300] if str(e) else ''}"


def run_tests() -> dict:
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-rs", *TESTS], cwd=ROOT, capture_output=True,
                       text=True, env={**os.environ, "PYTHONPATH": os.pathsep.join(
                           [str(ROOT / "src"), os.environ.get("PYTHONPATH", "")])})
    tail = (r.stdout + r.stderr).strip().splitlines()
    return {"command": " ".join(["pytest", "-q", "-rs", *TESTS]), "rc": r.returncode,
            "passed": r.returncode == 0, "summary": tail[-1] if tail else "", "tail": tail[-40:],
            "seconds": time.perf_counter() - t0}


def live(name: str, **kw):
    """(backend, None) or (None, why not)."""
    from rtbench import tracers

    reason = tracers.availability(name)
    if reason is not None:
        return None, reason
    try:
        if kw:
            cls, _ = tracers._load(name)
            return cls(**kw), None
        return tracers.get(name), None
    except Exception as e:  # noqa: BLE001  recorded, the others go on
        return None, why(e)


def median_ms(fn, warmup, repeats):
    for _ in range(warmup):
        fn()
    ms = [float(fn()) for _ in range(repeats)]
    return {"median": float(np.median(ms)), "min": min(ms), "max": max(ms), "n": len(ms)}


def builders_step(args) -> dict:
    import cupy

    from rtbench import race
    from rtbench.core import shading
    from rtbench.core.camera import frame
    from rtbench.core.scenes import load_scene
    from rtbench.tracers.warp import BUILDERS

    scene = load_scene("cow")
    w, h = (512, 384) if args.quick else (1024, 768)
    cam = frame(scene, w, h)
    o, d = cam.rays(w, h)
    emb, reason = live("embree")
    if emb is None:
        return {"error": f"embree: {reason}"}
    hit = emb.trace(emb.prepare(scene), o, d)
    _, so, sd, st, _ = shading.shadow_rays(scene.triangles, cam.light, scene.ray_epsilon, o, d, hit.t, hit.tri)
    dev = [cupy.asarray(np.ascontiguousarray(a, np.float32)) for a in (o, d, np.full(len(o), np.inf, np.float32),
                                                                       so, sd, st)]
    out = {"scene": "cow", "width": w, "height": h, "primary_rays": len(o), "shadow_rays": len(so), "builders": {}}
    for name in BUILDERS:
        b, reason = live("warp", builder=name)
        if b is None:
            out["builders"][name] = {"error": reason}
            continue
        try:
            prep = b.prepare(scene)
            pm = median_ms(lambda: b.trace_device(prep, dev[0], dev[1], dev[2], False, True)[2], args.warmup, args.repeats)
            sm = median_ms(lambda: b.occluded_device(prep, dev[3], dev[4], dev[5], True)[1], args.warmup, args.repeats)
            t, tri, _ = b.trace_device(prep, dev[0], dev[1], dev[2], False, True)
            agree = float(((race.host(tri) >= 0) == (hit.tri >= 0)).mean())
            out["builders"][name] = {"build_ms": prep.timings.get("build_ms"), "primary_ms": pm, "shadow_ms": sm,
                                     "primary_grays_per_s": len(o) / pm["median"] / 1e6,
                                     "shadow_grays_per_s": len(so) / sm["median"] / 1e6 if len(so) else None,
                                     "hit_agreement_vs_embree": agree, "version": race.versions(b)}
        except Exception as e:  # noqa: BLE001
            out["builders"][name] = {"error": why(e)}
        finally:
            del b
    ok = {k: v for k, v in out["builders"].items() if "error" not in v and v["hit_agreement_vs_embree"] >= 0.999}
    if ok:
        out["best_warp_builder"] = min(ok, key=lambda k: ok[k]["primary_ms"]["median"] + ok[k]["shadow_ms"]["median"])
    return out


def embree_answers(emb, eprep, sets):
    """Embree's answers to each set (host), put into the sets (device) as the check's reference."""
    import cupy

    from rtbench import race

    for rs in sets.values():
        o, d, tm = race.host(rs.o), race.host(rs.d), race.host(rs.tmax)
        if rs.any_hit:
            rs.occluded = cupy.asarray(emb.occluded(eprep, o, d, tm))
        else:
            hh = emb.trace(eprep, o, d, None)
            rs.t, rs.tri = cupy.asarray(hh.t), cupy.asarray(hh.tri)


def race_step(args, log, best_builder) -> dict:
    from rtbench import race
    from rtbench.core.camera import frame
    from rtbench.core.scenes import load_scene
    from rtbench.kinds.effects import case_settings
    from rtbench.tracers.cuda.effects import render_on_device

    out = {"backends": {}, "cases": {}}
    live_b = {}
    for name in BACKENDS:
        b, reason = live(name, builder=best_builder) if name == "warp" and best_builder else live(name)
        if b is None:
            out["backends"][name] = {"unavailable": reason}
        else:
            live_b[name] = b
            out["backends"][name] = {"version": race.versions(b), "timing": race.timing_of(b)}
    gen = live_b.get("cuda")
    emb, reason = live("embree")
    if gen is None or emb is None:
        out["error"] = "the race needs cuda (the device pipeline's generator) and embree (the check): " + (
            out["backends"].get("cuda", {}).get("unavailable", "") if gen is None else str(reason))
        return out
    for case, (spec, w, h, fx_case) in CASES.items():
        if args.quick:
            w, h = w // 4, h // 4
        s = case_settings(fx_case)
        co = out["cases"][case] = {"scene": spec, "width": w, "height": h, "settings": s.label(), "rows": [],
                                   "frames": {}, "errors": {}}
        try:
            scene = load_scene(spec)
            cam = frame(scene, w, h)
            preps = {n: b.prepare(scene) for n, b in live_b.items()}
            sets, res = race.device_ray_sets(gen, preps["cuda"], cam, w, h, s)
            co["rays"] = {k: v.n for k, v in sets.items()}
            embree_answers(emb, emb.prepare(scene), sets)
        except Exception as e:  # noqa: BLE001
            co["errors"]["sets"] = why(e)
            co["traceback"] = traceback.format_exc()[-2000:]
            log.step("race", out)
            continue
        base = {"case": case, "scene": spec, "width": w, "height": h}
        for n, b in live_b.items():
            try:
                co["rows"] += [{**base, **r, "version": race.versions(b)}
                               for r in race.measure(b, preps[n], sets, args.warmup, args.repeats)]
            except Exception as e:  # noqa: BLE001
                co["errors"][n] = why(e)
            try:  # the whole frame through the one device pipeline (the same cupy code for every backend)
                co["frames"][f"{n} (device pipeline)"] = median_ms(
                    lambda: render_on_device(b, preps[n], cam, w, h, s)["frame_ms"], 1, max(3, args.repeats // 3))
            except Exception as e:  # noqa: BLE001
                co["errors"][f"{n} frame"] = why(e)
        try:
            mk = race.megakernel(gen, preps["cuda"], cam, w, h, s, args.warmup, args.repeats)
            if mk:
                co["rows"].append({**base, **mk, "version": race.versions(gen)})
        except Exception as e:  # noqa: BLE001
            co["errors"]["megakernel"] = why(e)
        co["ratios"] = race.ratios(co["rows"])
        for r in co["rows"]:
            if r.get("agreement") is not None and r["agreement"] < 0.999:
                co.setdefault("check_failures", []).append(f"{r['backend']} {r['ray_type']}: agreement "
                                                           f"{r['agreement']:.5f} with Embree")
        del sets, preps
        log.step("race", out)
    return out


def targets_step(race_out) -> list[dict]:
    from rtbench import race

    out = []
    for case, types, peer, target in TARGETS:
        rows = race_out.get("cases", {}).get(case, {}).get("rows", [])
        mine = race.combined([r for r in rows if r["backend"] == race.OURS], types)
        theirs = race.combined([r for r in rows if r["backend"] == peer], types)
        e = {"case": case, "ray_types": "+".join(types), "peer": peer, "target": target}
        if mine and theirs:
            ratio = mine["grays_per_s"] / theirs["grays_per_s"]
            e.update(cuda_grays_per_s=mine["grays_per_s"], peer_grays_per_s=theirs["grays_per_s"], ratio=ratio,
                     met=ratio >= target, short_by=None if ratio >= target else target / ratio)
        else:
            e["missing"] = "no rows for " + ("cuda" if not mine else peer)
        out.append(e)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="a quarter of each side (a smoke test)")
    ap.add_argument("--skip-tests", action="store_true")
    args = ap.parse_args(argv)
    if args.repeats < 1 or args.warmup < 0:
        print("gpu_race: --repeats must be >= 1 and --warmup >= 0", file=sys.stderr)
        return 2
    log = Log(Path(os.environ.get("OUT") or "out"))
    from rtbench import machine
    from rtbench.tracers.cuda import device_info, unavailable

    why_not = unavailable()
    gpu = None if why_not else device_info()
    log.data.update(gpu=gpu, cupy_unavailable=why_not, optix_caveat=machine.optix_caveat(gpu),
                    argv=sys.argv, repeats=args.repeats, warmup=args.warmup, quick=args.quick)
    try:
        from rtbench.results import _versions

        log.data["versions"] = _versions()
    except Exception as e:  # noqa: BLE001
        log.data["versions"] = why(e)
    log.write()
    if not args.skip_tests:
        log.step("tests", run_tests())
    if why_not:
        log.step("race", {"error": f"no GPU race here: {why_not}"})
        print(f"gpu_race: {why_not}", file=sys.stderr)
        return 1
    try:
        b = builders_step(args)
    except Exception as e:  # noqa: BLE001
        b = {"error": why(e), "traceback": traceback.format_exc()[-2000:]}
    log.step("builders", b)
    r = race_step(args, log, b.get("best_warp_builder"))
    log.step("race", r)
    t = targets_step(r)
    log.step("targets", t)
    for e in t:
        print(f"{e['case']:16s} {e['ray_types']:22s} cuda/{e['peer']:5s} "
              + (f"{e['ratio']:6.2f}x (target {e['target']}x) {'met' if e['met'] else 'MISSED'}"
                 if "ratio" in e else e.get("missing", "")))
    print(f"gpu_race: wrote {log.path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
