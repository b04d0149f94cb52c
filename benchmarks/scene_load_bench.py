"""Loading at scale (issue 18): the times and host memory of generating and loading big scenes,
each measured in a fresh process (the peak resident set VmHWM, reset by /proc/self/clear_refs
after the imports, over the resident set then), written as JSON with the machine's metadata.

    python benchmarks/scene_load_bench.py --out results/cpu-big-scenes/loading.json

Measured: grid:stanford-bunny:32x32 generated (71M triangles); soup:10000000; an OBJ of ~2M
triangles (grid:stanford-bunny:6x5 saved by trimesh, ~87 MB) loaded cold (no cache entry: the
fast OBJ path, validation, the cache written) and warm (from the cache, a memory map), and the
same with the cache off; the same scene as PLY cold and warm, as STL and GLB, as OFF cold, warm and
through trimesh's own reader (the general path, as before OFF's fast reader), and as ASCII PLY
and ASCII STL through the fast readers of rtbench.core.scenes.formats and through trimesh's readers.

    python benchmarks/scene_load_bench.py --big grid:stanford-bunny:47x47 --out results/cpu-big-scenes/loading-150m.json

With --big: that scene only, written as a binary PLY (float32 x y z, ``list uchar int``
triangles; under --tmp, deleted after) and loaded by rtbench's binary reader, by rtbench's general
path (trimesh's reader, as before that reader) and by ``trimesh.load(path, process=False)`` alone,
each in a fresh process under a --limit-gib address-space limit (a load past it is a row saying it
does not fit, not a machine swapping).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CHILD = r"""
import gc, json, os, sys, time
spec, cache, path = sys.argv[1], sys.argv[2], sys.argv[3]
os.environ["RTBENCH_SCENE_CACHE"] = cache
import resource
if len(sys.argv) > 4:  # an address-space limit, bytes: a MemoryError, not a machine swapping
    resource.setrlimit(resource.RLIMIT_AS, (int(sys.argv[4]),) * 2)
import tempfile
import numpy as np
from rtbench.core import scenes
from rtbench.core.scenes import formats
from rtbench.core.scenes.formats import obj, off, stl
from rtbench.core.bvh import stats  # noqa: F401  (numba and the readers loaded before the baseline)
obj.read_file(os.path.join(os.environ["RTBENCH_MODELS"], "cow.obj"))
for reader, text in ((off, b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n"),
                     (stl, b"solid\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\n"
                                b"vertex 0 1 0\nendloop\nendfacet\nendsolid\n")):
    with tempfile.NamedTemporaryFile() as tiny:  # numba's cached code loaded before the baseline
        tiny.write(text)
        tiny.flush()
        reader.read_file(tiny.name)
if path in ("general", "trimesh", "binary"):  # trimesh and the PLY readers loaded before the baseline too
    import trimesh
    from rtbench.core.scenes.formats import ply
    with tempfile.TemporaryDirectory() as d:
        tiny = ply.write_binary(os.path.join(d, "t.ply"), np.eye(3), [[0, 1, 2]])
        trimesh.load(str(tiny), process=False)
        scenes.load_scene(str(tiny))
if path == "general":  # the general readers alone (trimesh's, rtbench's OBJ parser): the before
    formats.FAST_TEXT_BYTES = 1 << 62
    ply.read_binary = lambda path, label: None
scenes.load_scene("cow")
gc.collect()
def status(key):
    for line in open("/proc/self/status", encoding="ascii"):
        if line.startswith(key + ":"):
            return int(line.split()[1]) * 1024
with open("/proc/self/clear_refs", "wb") as f:  # the peak (VmHWM) starts again from here
    f.write(b"5")
base = status("VmRSS")
t = time.perf_counter()
try:
    if path == "trimesh":
        s = trimesh.load(spec, process=False)
        nt, nv, nbytes = len(s.faces), len(s.vertices), s.vertices.nbytes + s.faces.nbytes
    else:
        s = scenes.load_scene(spec)
        nt, nv, nbytes = int(s.n_triangles), int(s.vertices.shape[0]), s.vertices.nbytes + s.faces.nbytes
except MemoryError:
    print(json.dumps({"spec": spec, "error": f"does not fit in {int(sys.argv[4]) / 2**30:g} GiB of address space",
                      "seconds_until_refused": time.perf_counter() - t, "peak_bytes_over_baseline": status("VmHWM") - base}))
    sys.exit(0)
dt = time.perf_counter() - t
peak = status("VmHWM")
print(json.dumps({"spec": spec, "seconds": dt, "triangles": nt, "vertices": nv,
                  "peak_bytes_over_baseline": int(peak - base), "bytes_per_triangle": (peak - base) / nt,
                  "array_bytes_per_triangle": nbytes / nt, "array_dtypes": [str(s.vertices.dtype), str(s.faces.dtype)]}))
"""


def child(spec: str, cache: str, path: str = "fast", limit: int | None = None) -> dict:
    r = subprocess.run([sys.executable, "-c", CHILD, spec, cache, path, *([str(limit)] if limit else [])],
                       capture_output=True, text=True)
    if r.returncode != 0:  # killed (the kernel's OOM killer) or a crash: its last line, not the bench's end
        return {"spec": spec, "error": f"exit {r.returncode}: " + (r.stderr.strip().splitlines() or [""])[-1][:300]}
    return json.loads(r.stdout.strip().splitlines()[-1])


def big(spec: str, tmp: str, limit_gib: float) -> dict:
    """The --big run: ``spec`` as a binary PLY, loaded three ways (see the module's doc)."""
    from rtbench.core.scenes import load_scene
    from rtbench.core.scenes.formats import ply

    limit = int(limit_gib * 2**30)
    with tempfile.TemporaryDirectory(dir=tmp) as d:
        t = time.perf_counter()
        s = load_scene(spec)
        gen = time.perf_counter() - t
        path = Path(d) / (spec.replace(":", "-") + ".ply")
        t = time.perf_counter()
        ply.write_binary(path, s.vertices, s.faces)
        write = time.perf_counter() - t
        nt = int(s.n_triangles)
        del s
        rows = []
        for label, how in [("rtbench load_scene, binary PLY reader (rtbench.core.scenes.formats.ply.read_binary)", "binary"),
                           ("rtbench load_scene, general path (trimesh's reader, then validation)", "general"),
                           ("trimesh.load(path, process=False) alone", "trimesh")]:
            r = child(str(path), "off", how, limit)
            r.update(what=label, reader=how, file_bytes=path.stat().st_size)
            rows.append(r)
            print(f"{label}: " + (f"{r['seconds']:.2f} s, {r['bytes_per_triangle']:.1f} B/tri" if "seconds" in r
                                  else r["error"]), file=sys.stderr)
    return {"scene": spec, "triangles": nt, "generate_seconds": gen, "write_ply_seconds": write,
            "address_space_limit_bytes": limit, "rows": rows}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    ap.add_argument("--big", metavar="SPEC", help="only this scene, as a binary PLY, rtbench's readers against trimesh's")
    ap.add_argument("--tmp", default=tempfile.gettempdir(), help="where --big writes its PLY (deleted after)")
    ap.add_argument("--limit-gib", type=float, default=20.0, help="address-space limit of each --big load")
    a = ap.parse_args()
    if a.big:
        import platform

        import numpy
        import trimesh

        from rtbench import results

        versions = {"python": platform.python_version(), "numpy": numpy.__version__, "trimesh": trimesh.__version__}
        out = {"versions": versions, "command": " ".join(sys.argv), "when": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
               "git": results.git_commit(), "machine": results.machine_metadata(), **big(a.big, a.tmp, a.limit_gib),
               "load_avg": os.getloadavg()}
        results.write_json(a.out, out)
        return 0
    import trimesh

    from rtbench import results
    from rtbench.core.scenes.formats import save
    from rtbench.core.scenes import load_scene

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        cache = os.path.join(tmp, "cache")
        s = load_scene("grid:stanford-bunny:6x5")
        obj, ply = save(s, Path(tmp) / "bunny30.obj"), save(s, Path(tmp) / "bunny30.ply")
        stl, glb, off = (save(s, Path(tmp) / f"bunny30.{e}") for e in ("stl", "glb", "off"))
        m = trimesh.Trimesh(s.vertices.astype("f8"), s.faces, process=False)
        ascii_ply, ascii_stl = Path(tmp) / "bunny30-ascii.ply", Path(tmp) / "bunny30-ascii.stl"
        ascii_ply.write_bytes(m.export(file_type="ply", encoding="ascii"))
        ascii_stl.write_text(m.export(file_type="stl_ascii"), encoding="ascii")
        del m
        del s
        for label, spec, c, *how in [
            ("generate grid:stanford-bunny:32x32", "grid:stanford-bunny:32x32", "off"),
            ("generate soup:10000000", "soup:10000000", "off"),
            ("OBJ, cache off (parse + validate)", str(obj), "off"),
            ("OBJ, first load (parse + validate + cache entry written)", str(obj), cache),
            ("OBJ, second load (from the cache)", str(obj), cache),
            ("PLY, first load", str(ply), cache),
            ("PLY, second load (from the cache)", str(ply), cache),
            ("ASCII PLY, cache off (parse + validate)", str(ascii_ply), "off"),
            ("ASCII PLY, cache off, trimesh's reader (the general path)", str(ascii_ply), "off", "general"),
            ("STL, cache off", str(stl), "off"),
            ("ASCII STL, cache off (parse + validate)", str(ascii_stl), "off"),
            ("ASCII STL, cache off, trimesh's reader (the general path)", str(ascii_stl), "off", "general"),
            ("GLB, cache off", str(glb), "off"),
            ("OFF, cache off (parse + validate)", str(off), "off"),
            ("OFF, first load (parse + validate + cache entry written)", str(off), cache),
            ("OFF, second load (from the cache)", str(off), cache),
            ("OFF, cache off, trimesh's text reader (the general path)", str(off), "off", "general"),
        ]:
            r = child(spec, c, *how)
            r["what"] = label
            r["file_bytes"] = os.path.getsize(spec) if os.path.isfile(spec) else None
            rows.append(r)
            print(f"{label}: {r['seconds']:.2f} s, {r['bytes_per_triangle']:.1f} B/tri", file=sys.stderr)
    out = {"command": " ".join(sys.argv), "when": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
           "git": results.git_commit(), "machine": results.machine_metadata(), "load_avg": os.getloadavg(),
           "rows": rows}
    results.write_json(a.out, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
