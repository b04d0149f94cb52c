"""The `cuda` backend's device benchmark: correctness first, then its kernel timed.

    RTBENCH_COMMIT=$(git rev-parse HEAD) python benchmarks/bench_fast.py --out bench.json

1. correctness: rtbench.core.compare against Embree (binned, lbvh and lbvh-treelet BVHs) on
   sphere, cow, stanford-bunny, plane:32768 at 640x480 and 1920x1080; the frame against
   Embree's frame (PSNR, hits, shadow rays); the GPU LBVH against its numpy twin, node for node;
2. speed: the full frame (CUDA events per frame, all frames queued behind a GPU-side gate so
   launch gaps are not timed; warm-up, then the median of the repeats), under the name
   fast.DEFAULT as in the earlier bench-*.json (section "variants", which held every variant
   until they were dropped: docs/fast-kernel-notes.md), primary-only and shadow-only rays/s
   through the trace kernel, block sizes;
3. the GPU LBVH: build time (median of repeats, after a warm-up) and SAH cost beside the CPU
   binned builder's, frames on its trees;
4. coarse to fine: the refine kernels (in place and compacted) against the full frame, GPU time.
Every section is guarded: a failure is written into the JSON and the next section runs.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import statistics
import sys
import time
import traceback
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT / "src") not in sys.path:
    sys.path.insert(0, str(ROOT / "src"))

import numpy as np  # noqa: E402

TIMED_GATE = 40_000_000  # cycles (~20 ms): longer than enqueueing the repeats behind it


def log(*a):
    print(time.strftime("%H:%M:%S"), *a, flush=True)


def guarded(report, key):
    def deco(fn):
        def run(*a, **k):
            t0 = time.perf_counter()
            try:
                report[key] = fn(*a, **k)
            except Exception as e:  # keep going: one failing section must not cost the run
                report.setdefault("errors", {})[key] = f"{type(e).__name__}: {e}\n{traceback.format_exc()[-3000:]}"
                log("FAILED", key, type(e).__name__, e)
            report.setdefault("section_s", {})[key] = round(time.perf_counter() - t0, 2)
            log("done", key, f"{time.perf_counter() - t0:.1f}s")
        return run
    return deco


def time_queued(be, launch, repeats, warmup=3):
    """Per-launch GPU ms of `repeats` launch() calls queued back to back behind a gate (one
    event between each two), after `warmup` untimed ones."""
    import cupy

    for _ in range(warmup):
        launch()
    cupy.cuda.Device().synchronize()
    ev = [cupy.cuda.Event() for _ in range(repeats + 1)]
    be.gate(TIMED_GATE)
    ev[0].record()
    for r in range(repeats):
        launch()
        ev[r + 1].record()
    ev[-1].synchronize()
    ms = [cupy.cuda.get_elapsed_time(ev[r], ev[r + 1]) for r in range(repeats)]
    return {"median_ms": statistics.median(ms), "min_ms": min(ms), "max_ms": max(ms), "repeats": repeats}


def time_frames(be, prep, b, repeats, warmup=3):
    """Full frames (the megakernel's counters only sum hits: no reset between the timed ones)."""
    for _ in range(warmup):
        be.launch_frame(prep, b)
    return time_queued(be, lambda: be.launch_frame(prep, b, reset=False), repeats, warmup=0)


def time_primary(be, prep, b, repeats, warmup=3):
    """The primary-rays-only kernel over the frame's pixels, timed like the frames."""
    import cupy

    n = b["rows"] * b["width"]
    out_t, out_tri = cupy.empty(n, cupy.float32), cupy.empty(n, cupy.int32)
    return time_queued(be, lambda: be.launch_primary(prep, b, out_t, out_tri), repeats, warmup)


def time_trace(be, prep, rays, any_hit, repeats, warmup=3):
    out = be.trace_buffers(rays[0].shape[0])
    return time_queued(be, lambda: be.launch_trace(prep, rays, out, any_hit), repeats, warmup)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="bench.json")
    ap.add_argument("--repeats", type=int, default=50)
    ap.add_argument("--sections", default="meta,correct,variants,blocks,rays,lbvh,refine")
    ap.add_argument("--big", default="plane:8388608", help="the large LBVH scene")
    ap.add_argument("--binned-big", action="store_true", help="also build the large scene with binned (slow)")
    args = ap.parse_args(argv)
    sections = set(args.sections.split(","))
    unknown = sections - {"meta", "correct", "variants", "blocks", "rays", "lbvh", "refine"}
    if unknown:
        print(f"bench_fast: unknown section(s) {', '.join(sorted(unknown))}", file=sys.stderr)
        return 2

    from rtbench import tracers
    from rtbench.core import bvh as bvhmod
    from rtbench.core import shading
    from rtbench.core.bvh.stats import sah_cost
    from rtbench.tracers.cuda import upload_rays
    from rtbench.core.camera import frame
    from rtbench.core.compare import compare
    from rtbench.core.scenes import load_scene
    from rtbench.tracers.cuda import device_info, lbvh, to_device
    from rtbench.tracers.cuda.fast import DEFAULT, FastBackend

    report = {"date": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
              "commit": os.environ.get("RTBENCH_COMMIT", "?"), "argv": sys.argv, "default_variant": DEFAULT}
    why = tracers.availability("cuda")
    if why:
        report["unavailable"] = why
        Path(args.out).write_text(json.dumps(report, indent=2), encoding="utf-8")
        log("cuda unavailable:", why)
        return 1
    import cupy

    from rtbench.tracers.embree import EmbreeBackend

    emb = EmbreeBackend()
    scenes = {}

    def scene(name):
        if name not in scenes:
            scenes[name] = load_scene(name)
        return scenes[name]

    preps = {}

    def prepared(name):
        if name not in preps:
            preps[name] = FastBackend(count=False).prepare(scene(name))
        return preps[name]

    def save():
        Path(args.out).write_text(json.dumps(report, indent=2, default=float), encoding="utf-8")

    @guarded(report, "meta")
    def meta():
        info = device_info()
        info["cupy"] = cupy.__version__
        info["numpy"] = np.__version__
        info["python"] = sys.version.split()[0]
        info["kernels"] = FastBackend().kernel_attributes()
        return info

    @guarded(report, "correct")
    def correct():
        out = []
        for builder in ("binned", "lbvh", "lbvh-treelet"):
            for s in ("sphere", "cow", "stanford-bunny", "plane:32768"):
                for w, h in ((640, 480), (1920, 1080)):
                    r = compare(FastBackend(builder=builder), emb, scene(s), w, h)
                    r["builder"], r["variant"] = builder, DEFAULT
                    out.append(r)
                    log("compare", builder, s, w, h, "passed" if r["passed"] else r["failures"])
        return out

    @guarded(report, "checks")
    def checks():
        res = {}
        for s in ("sphere", "cow", "stanford-bunny", "plane:32768"):
            sc = scene(s)
            dev = lbvh.build_device(to_device(sc.triangles, "tris"))
            ref_nodes, ref_order, ref_depth = lbvh.reference(sc.triangles)
            gn = lbvh.to_host_nodes(dev["nodes"])
            same = (len(gn) == len(ref_nodes) and gn.tobytes() == ref_nodes.tobytes()
                    and np.array_equal(dev["tri_order"].get(), ref_order))
            res[s] = {"lbvh_equals_reference": bool(same), "depth": dev["depth"], "ref_depth": ref_depth}
            log("checks", s, res[s])
        return res

    def frame_check(be, prep, sc, w, h, ref_img, ref_counts):
        f = be.render(prep, frame(sc, w, h), w, h)
        p = shading.psnr(ref_img, f.image)
        return {"psnr_db": None if p == float("inf") else p, "hits": f.counters["hits"],
                "shadow_rays": f.counters["shadow_rays"], "ref_hits": ref_counts[0], "ref_shadow_rays": ref_counts[1]}

    def ref_frame(sc, w, h):
        cam = frame(sc, w, h)
        pr = emb.prepare(sc)
        img = emb.render(pr, cam, w, h).image
        o, d = cam.rays(w, h)
        hh = emb.trace(pr, o, d)
        idx, *_ = shading.shadow_rays(sc.triangles, cam.light, sc.ray_epsilon, o, d, hh.t, hh.tri)
        return img, (int((hh.tri >= 0).sum()), int(len(idx))), (o, d, hh)

    FRAME_CASES = (("cow", 1024, 768), ("stanford-bunny", 1920, 1080), ("sphere", 1024, 768),
                   ("plane:2097152", 1920, 1080))

    @guarded(report, "variants")
    def variants():
        out = {}
        for s, w, h in FRAME_CASES:
            sc = scene(s)
            ref_img, ref_counts, _ = ref_frame(sc, w, h)
            prep = prepared(s)
            cam = frame(sc, w, h)
            rows = {}
            for name in (DEFAULT,):
                try:
                    be = FastBackend(count=False)
                    chk = frame_check(be, prep, sc, w, h, ref_img, ref_counts)
                    b = be.frame_buffers(prep, cam, w, h)
                    t = time_frames(be, prep, b, args.repeats)
                    t.update(chk, fps=1e3 / t["median_ms"])
                    p = time_primary(be, prep, b, args.repeats)
                    t["primary_only"] = dict(p, grays_per_s=w * h / p["median_ms"] / 1e6)
                    rows[name] = t
                    log("frame", s, w, h, name, f"{t['median_ms'] * 1e3:.1f} us", f"{t['fps']:.0f} fps",
                        f"primary {t['primary_only']['grays_per_s']:.1f} Grays/s", "psnr", chk["psnr_db"])
                except Exception as e:
                    rows[name] = {"error": f"{type(e).__name__}: {e}"}
                    log("FAILED variant", name, e)
            # the counting build of the default, outside the timed runs
            f = FastBackend(count=True).render(prep, cam, w, h)
            out[f"{s}@{w}x{h}"] = {"triangles": sc.n_triangles, "bvh": prep.bvh_stats, "variants": rows,
                                   "counters": f.counters, "build_ms": prep.timings["build_ms"],
                                   "upload_ms": prep.timings["upload_ms"], "render_timings": f.timings}
            save()
        return out

    @guarded(report, "blocks")
    def blocks():
        out = {}
        for s, w, h in FRAME_CASES[:2]:
            sc = scene(s)
            prep = prepared(s)
            cam = frame(sc, w, h)
            rows = {}
            for name in (DEFAULT,):
                for blk in ((8, 8), (16, 16), (8, 4), (16, 8), (32, 2), (8, 16), (32, 4), (16, 4)):
                    be = FastBackend(count=False, block=blk)
                    b = be.frame_buffers(prep, cam, w, h)
                    t = time_frames(be, prep, b, args.repeats)
                    rows[f"{name} {blk[0]}x{blk[1]}"] = t
                    log("block", s, name, blk, f"{t['median_ms'] * 1e3:.1f} us")
            out[f"{s}@{w}x{h}"] = rows
        return out

    @guarded(report, "rays")
    def rays():
        out = {}
        for s, w, h in FRAME_CASES:
            sc = scene(s)
            _, _, (o, d, hh) = ref_frame(sc, w, h)
            cam = frame(sc, w, h)
            idx, so, sd, st, _ = shading.shadow_rays(sc.triangles, cam.light, sc.ray_epsilon, o, d, hh.t, hh.tri)
            prep = prepared(s)
            rows = {}
            for name in (DEFAULT,):
                be = FastBackend(count=False)
                prim = time_trace(be, prep, upload_rays(o, d, None), False, args.repeats)
                shad = time_trace(be, prep, upload_rays(so, sd, st), True, args.repeats)
                rows[name] = {"primary": dict(prim, rays=len(o), grays_per_s=len(o) / prim["median_ms"] / 1e6),
                              "shadow": dict(shad, rays=len(so), grays_per_s=len(so) / shad["median_ms"] / 1e6)}
                log("rays", s, name, f"primary {rows[name]['primary']['grays_per_s']:.2f} Grays/s",
                    f"shadow {rows[name]['shadow']['grays_per_s']:.2f} Grays/s")
            out[f"{s}@{w}x{h}"] = rows
        return out

    @guarded(report, "lbvh")
    def lbvh_bench():
        out = {}
        for s in ("sphere", "cow", "stanford-bunny", "plane:32768", "plane:2097152", args.big):
            sc = scene(s)
            tri3 = to_device(sc.triangles, "tris")
            row = {"triangles": sc.n_triangles}
            for tl in (False, True):
                lbvh.build_device(tri3, treelet=tl)  # warm-up (compiles)
                runs = [lbvh.build_device(tri3, treelet=tl) for _ in range(5)]
                ms = [r["build_ms"] for r in runs]
                key = "treelet" if tl else "plain"
                row[key] = {"build_ms_median": statistics.median(ms), "build_ms_min": min(ms),
                            "phase_ms": runs[-1]["phase_ms"], "stats": lbvh.stats(runs[-1])}
                del runs
            del tri3
            st = row["plain"]["stats"]
            row.update(build_ms_median=row["plain"]["build_ms_median"], stats=st)
            if sc.n_triangles <= 2_200_000 or args.binned_big:
                t0 = time.perf_counter()
                b = bvhmod.build(sc, "binned")
                row["binned_build_ms"] = b.build_s * 1e3
                row["binned_wall_ms"] = (time.perf_counter() - t0) * 1e3
                row["binned_sah"] = sah_cost(b.nodes)
                row["sah_ratio"] = st["sah_cost"] / row["binned_sah"]
                row["treelet_sah_ratio"] = row["treelet"]["stats"]["sah_cost"] / row["binned_sah"]
            log("lbvh", s, f"{row['build_ms_median']:.2f} ms", "sah", st["sah_cost"], row.get("sah_ratio"),
                f"treelet {row['treelet']['build_ms_median']:.2f} ms", row.get("treelet_sah_ratio"))
            out[s] = row
            save()
        # frames on the big scene with the GPU tree
        sc = scene(args.big)
        w, h = 1920, 1080
        prep = FastBackend(builder="lbvh", count=False).prepare(sc)
        cam = frame(sc, w, h)
        for name in (DEFAULT,):
            be = FastBackend(builder="lbvh", count=False)
            b = be.frame_buffers(prep, cam, w, h)
            t = time_frames(be, prep, b, args.repeats)
            t["fps"] = 1e3 / t["median_ms"]
            out[f"frame {args.big}@{w}x{h} lbvh {name}"] = dict(t, upload_ms=prep.timings["upload_ms"],
                                                               build_ms=prep.timings["build_ms"])
            log("frame big lbvh", name, f"{t['median_ms'] * 1e3:.1f} us", f"{t['fps']:.0f} fps")
        return out

    @guarded(report, "refine")
    def refine():
        """Coarse to fine on GPU time: the default's megakernel frame against refine_coarse +
        refine_fine, the refined pixels traced in place or from the compacted queue."""
        out = {}
        be = FastBackend(count=False)
        for s in ("cow", "stanford-bunny", "sphere"):
            sc = scene(s)
            prep = prepared(s)
            for w, h in ((1024, 768), (1920, 1080), (3840, 2160)):
                cam = frame(sc, w, h)
                full = time_frames(be, prep, be.frame_buffers(prep, cam, w, h), args.repeats)
                full_img = be.render(prep, cam, w, h).image
                row = {"full": full}
                for step in (2, 4, 8):
                    for compact in (False, True):
                        be.render_refined(prep, cam, w, h, step, compact=compact)  # warm-up
                        runs = [be.render_refined(prep, cam, w, h, step, compact=compact)
                                for _ in range(max(5, args.repeats // 2))]
                        ms = [r["frame_ms"] for r in runs]
                        r = runs[-1]
                        row[f"step{step}-{'compact' if compact else 'inplace'}"] = {
                            "median_ms": statistics.median(ms), "min_ms": min(ms), "max_ms": max(ms),
                            "repeats": len(ms), "speedup": full["median_ms"] / statistics.median(ms),
                            "primary_rays": r["primary_rays"], "shadow_rays": r["shadow_rays"],
                            "psnr_db": shading.psnr(full_img, r["image"])}
                        log("refine", s, w, h, step, "compact" if compact else "inplace",
                            f"{statistics.median(ms) * 1e3:.1f} us vs full {full['median_ms'] * 1e3:.1f} us")
                out[f"{s}@{w}x{h}"] = row
            save()
        return out

    funcs = {"meta": meta, "correct": correct, "checks": checks, "variants": variants, "blocks": blocks,
             "rays": rays, "lbvh": lbvh_bench, "refine": refine}
    for k in ("meta", "checks", "correct", "variants", "blocks", "rays", "lbvh", "refine"):
        if k in sections or (k == "checks" and "correct" in sections):
            log("section", k)
            funcs[k]()
            save()
    save()
    log("wrote", args.out, "errors:", list(report.get("errors", {})))
    return 0 if not report.get("errors") else 1


if __name__ == "__main__":
    sys.exit(main())
