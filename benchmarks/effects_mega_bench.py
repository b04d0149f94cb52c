"""The `cuda` effects megakernel against the wavefront on issue 17's three speed targets (GPU).

    python benchmarks/effects_mega_bench.py --out results/gpu-effects-mega/bench.json

Cases: AO 16 spp and the diffuse bounce 16 spp on stanford-bunny+floor at 1920x1080, the glass
cow on a mirror floor (reflection, refraction, hard shadows, depth 4) at 1024x768. Per case and
mode (FastBackend(effects_mode=...)): the frame's GPU time (median of --repeats after a warm-up
frame; the megakernel's between events behind the gate, the wavefront's between events around
its cupy steps), FPS, rays by type, the frame's rays/s; the megakernel's image and ray counts
against the wavefront's. A megakernel traces every ray type in one launch, so it has no
per-ray-type GPU time: its 'ao_rays_per_frame_s' is the case's own ray type over the whole
frame's time (the primary rays and shading included: a lower bound of that type's rate). The
wavefront's per-ray-type rates (its trace kernel alone, each launch timed) are reported beside.
Exit 0 when every megakernel frame agrees with the wavefront's (PSNR >= 50 dB, ray counts within
1e-4).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

CASES = {  # name -> (effects, spp, depth, material, scene, width, height, issue 17's target)
    "ao": ("ao", 16, 0, None, "stanford-bunny+floor", 1920, 1080, "ao >= 12 Grays/s"),
    "diffuse": ("diffuse", 16, 0, None, "stanford-bunny+floor", 1920, 1080, "diffuse >= 6 Grays/s"),
    "glass-on-mirror": ("reflection,refraction,shadows", 1, 4, "glass,mirror", "cow+floor", 1024, 768,
                        ">= 6000 FPS"),
}


def main(argv=None) -> int:
    from rtbench.core import effects
    from rtbench.core.camera import frame
    from rtbench.core.scenes import load_scene
    from rtbench.core.shading import psnr
    from rtbench.tracers.cuda import device_info
    from rtbench.tracers.cuda import effects_mega as em
    from rtbench.tracers.cuda.fast import FastBackend

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--blocks", default="8x16,16x8,32x4,8x8,16x16",
                    help="the megakernel's block shapes to time too (the first is the default's)")
    ap.add_argument("--maxregs", default="64,72",
                    help="register caps to time the megakernel with too (NVRTC --maxrregcount)")
    ap.add_argument("--out", default="runs/effects-mega-bench.json")
    a = ap.parse_args(argv)
    rows, ok, preps = [], True, {}
    for case in a.cases.split(","):
        eff, spp, depth, mat, spec, w, h, target = CASES[case]
        s = effects.settings(eff, spp=spp, depth=depth, material=mat)
        if spec not in preps:
            t0 = time.perf_counter()
            scene = load_scene(spec)
            preps[spec] = FastBackend().prepare(scene)
            print(f"{spec}: {scene.n_triangles} triangles prepared in {time.perf_counter() - t0:.1f} s", flush=True)
        prep = preps[spec]
        cam = frame(prep.scene, w, h)
        row = {"case": case, "scene": spec, "width": w, "height": h, "effects": eff, "spp": spp, "depth": depth,
               "material": f"{s.material},{s.floor_material}", "target": target}
        f = em.kernel(em.flags(s))
        row["mega_kernel"] = {"registers": int(f.num_regs), "local_bytes": int(f.local_size_bytes)}
        images = {}
        for mode in ("wavefront", "mega"):
            b = FastBackend(effects_mode=mode)
            effects.render_frame(b, prep, cam, w, h, s)  # warm-up: compiles, allocates
            frames = [effects.render_frame(b, prep, cam, w, h, s) for _ in range(max(1, a.repeats))]
            ms = sorted(fr["frame_ms"] for fr in frames)
            med = float(np.median(ms))
            rays = frames[-1]["rays"]
            n = int(sum(rays.values()))
            images[mode] = (frames[-1]["image"], rays)
            m = {"frame_ms": med, "frame_ms_min": ms[0], "frame_ms_max": ms[-1], "fps": 1e3 / med,
                 "rays": {k: v for k, v in rays.items() if v}, "rays_per_frame": n,
                 "frame_grays_per_s": n / med / 1e6, "wall_ms": float(np.median([fr["wall_ms"] for fr in frames]))}
            main_type = case if case in rays else None
            if main_type:
                m[f"{main_type}_rays_per_frame_s"] = rays[main_type] / med / 1e6  # Grays/s
            if mode == "wavefront":  # each trace launch timed on its own: the per-ray-type rates
                res = b.render_effects(prep, cam, w, h, s, timed_=True)["result"]
                m["trace_grays_per_s"] = {k: res.rays[k] / res.trace_ms[k] / 1e6 for k in res.rays
                                          if res.rays[k] and res.trace_ms[k] > 0}
            row[mode] = m
            if mode == "mega":  # other block shapes (FastBackend(block=...)), the same frame
                m["by_block"] = {}
                for shape in a.blocks.split(","):
                    bb = FastBackend(effects_mode="mega", block=tuple(int(v) for v in shape.split("x")))
                    effects.render_frame(bb, prep, cam, w, h, s)
                    m["by_block"][shape] = float(np.median([effects.render_frame(bb, prep, cam, w, h, s)["frame_ms"]
                                                            for _ in range(max(1, a.repeats))]))
                print(f"{case} mega by block (ms): " + ", ".join(f"{k} {v:.3f}" for k, v in m["by_block"].items()),
                      flush=True)
                m["by_maxreg"] = {}
                for cap in filter(None, (int(v) for v in a.maxregs.split(",") if v)):
                    em.render_mega(b, prep, cam, w, h, s, maxreg=cap)
                    f = em.kernel(em.flags(s), cap)
                    m["by_maxreg"][str(cap)] = {
                        "frame_ms": float(np.median([em.render_mega(b, prep, cam, w, h, s, maxreg=cap)["frame_ms"]
                                                     for _ in range(max(1, a.repeats))])),
                        "registers": int(f.num_regs), "local_bytes": int(f.local_size_bytes)}
                print(f"{case} mega by register cap: " + ", ".join(
                    f"{k}: {v['frame_ms']:.3f} ms ({v['registers']} regs)" for k, v in m["by_maxreg"].items()), flush=True)
            print(f"{case} {mode}: {med:.3f} ms ({1e3 / med:.0f} FPS), {n / 1e6:.2f} Mrays, "
                  f"{n / med / 1e6:.2f} Grays/s over the frame"
                  + (f", {main_type} {m[f'{main_type}_rays_per_frame_s']:.2f} Grays/s of frame time" if main_type else ""),
                  flush=True)
        (ia, ra), (ib, rb) = images["mega"], images["wavefront"]
        p = psnr(ib, ia)
        row["mega_vs_wavefront"] = {"psnr_db": p if np.isfinite(p) else None, "identical": bool(np.array_equal(ia, ib)),
                                    "pixels_differing": float((ia != ib).any(axis=2).mean()),
                                    "rays_equal": ra == rb}
        agree = (not np.isfinite(p) or p >= 50) and all(abs(ra[k] - rb[k]) <= max(2, 1e-4 * rb[k]) for k in rb)
        ok &= agree
        row["speedup"] = row["wavefront"]["frame_ms"] / row["mega"]["frame_ms"]
        print(f"{case}: mega x{row['speedup']:.1f} the wavefront; images {'identical' if row['mega_vs_wavefront']['identical'] else f'{p:.1f} dB'}"
              f", rays {'equal' if ra == rb else 'DIFFER'}; target {target}", flush=True)
        rows.append(row)
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10).stdout.strip()
    except OSError:
        commit = ""
    import os

    meta = {"command": " ".join(sys.argv), "commit": commit or os.environ.get("RTBENCH_COMMIT", ""),
            "date": dt.datetime.now(dt.timezone.utc).isoformat(), "host": platform.node(), "device": device_info(),
            "timing": "GPU time between CUDA events (megakernel: one launch behind the gate; wavefront: its "
                      "cupy steps, host launch gaps included)", "repeats": a.repeats}
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps({**meta, "rows": rows}, indent=2), encoding="utf-8")
    print("agree" if ok else "MEGAKERNEL DISAGREES", "->", a.out)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
