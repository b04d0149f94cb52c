"""rtbench compare with effects for backends x scenes x effects, one JSON report (issue 17).

    python benchmarks/effects_check.py --backends numba --out effects-check.json
    python benchmarks/effects_check.py --backends cuda,cuda-thesis,warp,optix --out effects-check-gpu.json
    python benchmarks/effects_check.py --backends cuda --effects-mode mega --out effects-check-mega.json

Each effect alone (with hard shadows where it lights), then all of them together, on cow+floor and
stanford-bunny+floor at 640x480 (spp 4, depth 4; the glass cow on a mirror floor as its own case):
per ray type the agreement with Embree and both rays/s, the image's PSNR; exit 0 when all pass.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

CASES = {  # name -> (effects, material or None)
    "shadows": ("shadows", None),
    "soft-shadows": ("soft-shadows", None),
    "reflection": ("reflection,shadows", None),
    "refraction": ("refraction,shadows", None),
    "ao": ("ao", None),
    "diffuse": ("diffuse,shadows", None),
    "glass-on-mirror": ("reflection,refraction,shadows", "glass,mirror"),
    "all": ("reflection,refraction,soft-shadows,ao,diffuse", None),
}


def main(argv=None) -> int:
    from rtbench import tracers
    from rtbench.core import effects
    from rtbench.core.bvh import build
    from rtbench.core.compare import compare_effects, format_effects_report
    from rtbench.core.errors import RtbenchError
    from rtbench.core.scenes import load_scene

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--backends", default="numba")
    ap.add_argument("--scenes", default="cow+floor,stanford-bunny+floor")
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--spp", type=int, default=4)
    ap.add_argument("--depth", type=int, default=4)
    ap.add_argument("--effects-mode", default=None,
                    help="run each backend's frames in this effects mode where its class declares it "
                         "(effects_modes; cuda: wavefront, mega); others skipped")
    ap.add_argument("--out", default="effects-check.json")
    a = ap.parse_args(argv)
    ref = tracers.get(tracers.REFERENCE)
    rows, ok = [], True
    for spec in a.scenes.split(","):
        scene = load_scene(spec)
        for bname in a.backends.split(","):
            why = tracers.availability(bname)
            if why:
                rows.append({"backend": bname, "scene": spec, "skipped": why})
                print(f"{bname}: skipped ({why})")
                continue
            b = tracers.get(bname)
            if a.effects_mode is not None:
                if a.effects_mode not in getattr(type(b), "effects_modes", ()):
                    why = f"declares no effects mode '{a.effects_mode}'"
                    rows.append({"backend": bname, "scene": spec, "skipped": why})
                    print(f"{bname}: skipped ({why})")
                    continue
                b = type(b)(effects_mode=a.effects_mode)
            bvh = None if b.own_bvh else build(scene)
            for case in a.cases.split(","):
                eff, mat = CASES[case]
                s = effects.settings(eff, spp=a.spp, depth=a.depth, material=mat)
                t0 = time.perf_counter()
                try:
                    res = compare_effects(b, ref, scene, a.width, a.height, s, bvh=bvh)
                except RtbenchError as e:  # a backend that cannot do an effect says why
                    res = {"backend": bname, "scene": spec, "error": str(e), "passed": False}
                res.update(case=case, seconds=time.perf_counter() - t0)
                ok &= bool(res["passed"]) or "cannot do" in res.get("error", "")
                rows.append(res)
                print(format_effects_report(res) if "error" not in res else f"{bname} {spec} {case}: {res['error']}",
                      flush=True)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    import datetime as dt
    import platform
    import subprocess

    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10).stdout.strip()
    except OSError:
        commit = ""
    meta = {"command": " ".join(sys.argv), "effects_mode": a.effects_mode, "commit": commit, "date": dt.datetime.now(dt.timezone.utc).isoformat(),
            "host": platform.node(), "cpu_count": __import__("os").cpu_count(),
            "backends": {n: tracers.get(n).describe() for n in a.backends.split(",") if tracers.availability(n) is None}}
    Path(a.out).write_text(json.dumps({**meta, "rows": rows}, indent=2), encoding="utf-8")
    print("all passed" if ok else "FAILED", "->", a.out)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
