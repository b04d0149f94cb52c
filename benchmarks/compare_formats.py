"""Issue 18's check: a scene, and the same scene saved as PLY, STL, GLB (and OBJ, OFF), each pass
`rtbench compare` against Embree on a backend; one JSON with every result and the machine.

    python benchmarks/compare_formats.py --scene grid:stanford-bunny:4x4 --backend numba \
        --out results/cpu-big-scenes/compare-formats.json
"""

from __future__ import annotations

import argparse
import hashlib
import os
import sys
import tempfile
import time
from pathlib import Path


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scene", default="grid:stanford-bunny:4x4")
    ap.add_argument("--backend", default="numba")
    ap.add_argument("--formats", default="ply,stl,glb,obj,off")
    ap.add_argument("--width", type=int, default=1920)
    ap.add_argument("--height", type=int, default=1080)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    from rtbench import results, tracers
    from rtbench.core.compare import compare
    from rtbench.core.scenes.formats import save
    from rtbench.core.scenes import load_scene

    os.environ.setdefault("RTBENCH_SCENE_CACHE", "off")  # each file parsed, not served from a cache
    b, ref = tracers.get(a.backend), tracers.get("embree")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        scene = load_scene(a.scene)
        specs = [a.scene] + [str(save(scene, Path(tmp) / f"scene.{f}")) for f in a.formats.split(",")]
        del scene
        for spec in specs:
            s = load_scene(spec)
            t0 = time.perf_counter()
            r = compare(b, ref, s, a.width, a.height)
            is_file = os.path.isfile(spec)
            rows.append({**r, "scene": a.scene if not is_file else f"{a.scene} saved as {Path(spec).suffix[1:].upper()}",
                         "file_sha256": hashlib.sha256(Path(spec).read_bytes()).hexdigest() if is_file else None,
                         "file_bytes": os.path.getsize(spec) if is_file else None, "triangles": s.n_triangles,
                         "seconds": time.perf_counter() - t0})
            print(f"{rows[-1]['scene']}: {'passed' if r['passed'] else 'FAILED ' + '; '.join(r['failures'])}",
                  file=sys.stderr)
    out = {"command": " ".join(sys.argv), "when": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
           "git": results.git_commit(), "machine": results.machine_metadata(), "backend": b.describe(),
           "passed": all(r["passed"] for r in rows), "rows": rows}
    results.write_json(a.out, out)
    return 0 if out["passed"] else 1


if __name__ == "__main__":
    sys.exit(main())
