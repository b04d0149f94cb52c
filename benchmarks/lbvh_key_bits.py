"""What the Morton code's bits an axis do to the LBVH's SAH (issue 18): the numpy mirror of lbvh.cu
(lbvh.reference, the same tree as the GPU's) with CODE_BITS set lower, against the binned build.

The 71M-triangle bunny grid (32x32) is too big for a binned build here; the 4x4 grid at 9 bits an
axis has the cells a bunny that 32x32 had at 12, when the triangle id was packed into the key.

    python benchmarks/lbvh_key_bits.py --scene grid:stanford-bunny:4x4 --bits 9,21 --out results/fast-kernel/lbvh-key-bits.json
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="grid:stanford-bunny:4x4")
    ap.add_argument("--bits", default="9,21", help="bits an axis, comma-separated (at most 21)")
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    from rtbench import results
    from rtbench.core.bvh import build
    from rtbench.core.bvh.stats import sah_cost
    from rtbench.core.scenes import load_scene
    from rtbench.tracers.cuda import lbvh

    s = load_scene(a.scene)
    binned = sah_cost(build(s, "binned").nodes)
    res = {"what": __doc__.splitlines()[0], "git": results.git_commit(), "command": " ".join(sys.argv), "scene": a.scene,
           "triangles": s.n_triangles, "binned_sah": binned, "bits": {}}
    for cb in (int(b) for b in a.bits.split(",")):
        lbvh.CODE_BITS = cb
        nodes, _, depth = lbvh.reference(s.triangles)
        sah = sah_cost(nodes)
        res["bits"][cb] = {"sah_cost": sah, "ratio_to_binned": sah / binned, "depth": depth}
        print(f"{a.scene} {s.n_triangles:,} tris, {cb:2d} bits an axis: LBVH {sah / binned:.4f}x binned", flush=True)
    pathlib.Path(a.out).write_text(json.dumps(res, indent=1), encoding="utf-8")


if __name__ == "__main__":
    main()
