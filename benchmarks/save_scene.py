"""Save any rtbench scene (a family, a model, a file) as a mesh file of any format trimesh
writes: .obj .ply .stl .glb .off (issue 18: the same scene in every format, for compare).

    python benchmarks/save_scene.py grid:stanford-bunny:4x4 /tmp/bunny16.ply [more.stl ...]
"""

from __future__ import annotations

import hashlib
import sys

from rtbench.core.errors import RtbenchError
from rtbench.core.scenes.formats import save
from rtbench.core.scenes import load_scene


def main(argv) -> int:
    if len(argv) < 2:
        print(__doc__.strip(), file=sys.stderr)
        return 2
    try:
        scene = load_scene(argv[0])
        for out in argv[1:]:
            p = save(scene, out)
            h = hashlib.sha256(p.read_bytes()).hexdigest()
            print(f"{p}: {scene.n_triangles} triangles, {p.stat().st_size} bytes, sha256 {h}")
    except RtbenchError as e:
        print(f"save_scene: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
