"""The CPU at its real speed (issue 16): the `embree` backend's packet path against native Embree
on the same rays, the embreex path it replaces, numba's own tracer, and full frames.

    python benchmarks/bench_cpu.py --out results/cpu-embree-packets/bench.json
    python benchmarks/bench_cpu.py --cases cow:1024x768,stanford-bunny:1920x1080 --rounds 5 --out bench.json

Per case (scene at a resolution), in ROUNDS rounds, everything once a round (so a shared machine's
load falls on all of it alike; ratios are taken within a round, then their median):
1. check: ``compare`` of embree against embree-embreex (the same library: identical hits, t, image);
2. primary rays, in the order the backend's frame packs them (KxK-ish tiles): the native reference
   (benchmarks/embree_native.c, built here with the C compiler, run on a dump of those rays) and the
   backend's kernel, for each packet width K; embreex's path; numba's tracer;
3. shadow rays of that frame (from its hits, as the frame makes them): native and backend, per K;
   incoherent rays (from the hits, random directions: the effects' secondary rays), also natively
   one ray a call (K = 1); the anatomy of the primary rays (the hit rays alone, every ray missing);
4. full frames (render: primary + shading + shadow rays + image): embree (its one frame kernel),
   the host pipeline on the packet path, embree-embreex, numba.
Rates are rays per wall-clock second (best of the repeats in a round) and, for the traces, rays
per CPU second of the process (less sensitive to other processes on the machine).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NATIVE_SRC = ROOT / "benchmarks" / "embree_native.c"

import numpy as np  # noqa: E402


def log(*a):
    print(time.strftime("%H:%M:%S"), *a, file=sys.stderr, flush=True)


# --- the native reference --------------------------------------------------------------------

def compiler() -> str | None:
    for c in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if c and shutil.which(c):
            return shutil.which(c)
    return None


def build_native(out_dir) -> Path:
    """Compile benchmarks/embree_native.c into out_dir; RuntimeError (with the compiler's words) if it fails."""
    cc = compiler()
    if cc is None:
        raise RuntimeError("no C compiler (cc, gcc, clang or $CC)")
    exe = Path(out_dir) / "embree_native"
    cmd = [cc, "-O2", "-std=c11", "-Wall", "-Wextra", "-pthread", "-o", str(exe), str(NATIVE_SRC), "-ldl", "-lm"]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed: {r.stderr.strip()[-2000:]}")
    return exe


def dump_scene(path, scene) -> Path:
    v = np.ascontiguousarray(scene.vertices, np.float32).reshape(-1, 3)
    f = np.ascontiguousarray(scene.faces, np.uint32).reshape(-1, 3)
    with open(path, "wb") as fp:
        fp.write(b"RTBS" + np.array([len(v), len(f)], np.uint32).tobytes() + v.tobytes() + f.tobytes())
    return Path(path)


def dump_rays(path, o, d, tmax, occluded: bool) -> Path:
    n = len(o)
    tm = np.ascontiguousarray(np.broadcast_to(np.asarray(tmax, np.float32), (n,)))
    with open(path, "wb") as fp:
        fp.write(b"RTBR" + np.array([n, int(occluded)], np.uint32).tobytes())
        for a in (np.ascontiguousarray(o, np.float32), np.ascontiguousarray(d, np.float32), tm):
            fp.write(a.tobytes())
    return Path(path)


def run_native(exe, lib, scene_bin, rays_bin, K=16, repeats=10, threads=0, hits_out=None) -> dict:
    cmd = [str(exe), str(lib), str(scene_bin), str(rays_bin), str(K), str(repeats), str(threads)]
    if hits_out:
        cmd.append(str(hits_out))
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    if r.returncode != 0:
        raise RuntimeError(f"embree_native failed ({r.returncode}): {r.stderr.strip()[-1000:]}")
    return json.loads(r.stdout)


def read_native_hits(path, n, occluded: bool):
    raw = Path(path).read_bytes()
    if occluded:
        return np.frombuffer(raw, np.uint8, n).astype(bool)
    return np.frombuffer(raw, np.float32, n), np.frombuffer(raw, np.int32, n, offset=4 * n)


def tile_order(width, height, tw, th) -> np.ndarray:
    """Ray indices of a row-major width x height image in the order the backend packs a frame:
    tw x th tiles row by row, each tile row-major (embree_packets._lanes; inside the image)."""
    ys, xs = np.mgrid[0:height, 0:width]
    key = ((ys // th) * ((width + tw - 1) // tw) + xs // tw) * (tw * th) + (ys % th) * tw + xs % tw
    return np.argsort(key.ravel(), kind="stable")


# --- timing ------------------------------------------------------------------------------------

def timed(fn, repeats):
    """[(wall s, process CPU s)] of repeats calls of fn (warm)."""
    out = []
    for _ in range(repeats):
        w0, c0 = time.perf_counter(), time.process_time()
        fn()
        out.append((time.perf_counter() - w0, time.process_time() - c0))
    return out


def rates(n, samples):
    walls = sorted(w for w, _ in samples)
    cpus = sorted(c for _, c in samples)
    return {"rays_per_s_best": n / walls[0], "rays_per_s_median": n / statistics.median(walls),
            "rays_per_cpu_s": n / statistics.median(cpus) if statistics.median(cpus) > 0 else None}


def numba_threads():
    import numba

    return numba.get_num_threads()


def med(xs):
    xs = [x for x in xs if x is not None]
    return statistics.median(xs) if xs else None


# --- one case ----------------------------------------------------------------------------------

def _host_pipeline_class():
    from rtbench.tracers.embree import EmbreeBackend

    class HostPipeline(EmbreeBackend):
        fused = False

    return HostPipeline


def bench_case(spec, width, height, rounds, repeats, frames, widths, native_exe, work, models=None, threads=0):
    from rtbench import tracers
    from rtbench.core import bvh as bvhmod
    from rtbench.core import shading
    from rtbench.core.camera import frame
    from rtbench.core.compare import compare
    from rtbench.core.scenes import load_scene
    from rtbench.tracers.embree import EmbreeBackend, EmbreexBackend
    from rtbench.tracers.embree_packets import TILES

    HostPipeline = _host_pipeline_class()
    scene = load_scene(spec, models)
    cam = frame(scene, width, height)
    o, d = cam.rays(width, height)
    n = len(o)
    out = {"scene": scene.name, "triangles": scene.n_triangles, "width": width, "height": height, "rays": n}

    t = threads or None
    emb = EmbreeBackend(threads=t)
    if emb.lib is None:
        raise RuntimeError(f"embree has no packet path here: {emb.path}")
    ref = EmbreexBackend(threads=t)
    nb_be = tracers.get("numba")
    log(spec, f"{width}x{height}: check against embree-embreex")
    chk = compare(emb, ref, scene, width, height, repeats=1)
    out["check"] = {k: chk[k] for k in ("hit_agreement", "triangle_agreement", "t_rel_err_max", "shadow_agreement",
                                        "image_identical", "passed")}
    by_k = {K: EmbreeBackend(threads=t, packet_width=K) for K in widths}  # traces and frames K-wide
    prep = {K: b.prepare(scene) for K, b in by_k.items()}
    pe = emb.prepare(scene)
    pr = ref.prepare(scene)
    host = HostPipeline(threads=t)  # the packet path's traces under the host pipeline's frame
    ph = host.prepare(scene)
    pn = nb_be.prepare(scene, bvh=bvhmod.build(scene))

    # the frame's shadow rays, from the packet path's hits (identical to embreex's: the check)
    h = emb.trace(pe, o, d, width=width)
    idx, so, sd, st, ndl = shading.shadow_rays(scene.triangles, cam.light, scene.ray_epsilon, o, d, h.t, h.tri)
    out["shadow_rays"] = int(len(so))
    scene_bin = dump_scene(Path(work) / "scene.bin", scene)
    rays_bin = {}
    if native_exe:
        for K in widths:
            perm = tile_order(width, height, *TILES[K])
            rays_bin[K] = dump_rays(Path(work) / f"primary{K}.bin", o[perm], d[perm], 1e37, False)
        shadow_bin = dump_rays(Path(work) / "shadow.bin", so, sd, st, True)
        # the native reference's hits are the backend's, ray for ray
        K = emb.K
        perm = tile_order(width, height, *TILES[K])
        run_native(native_exe, emb.lib.path, scene_bin, rays_bin[K], K, 1, 0, Path(work) / "hits.bin")
        t_nat, tri_nat = read_native_hits(Path(work) / "hits.bin", n, False)
        run_native(native_exe, emb.lib.path, scene_bin, shadow_bin, K, 1, 0, Path(work) / "occ.bin")
        occ_nat = read_native_hits(Path(work) / "occ.bin", len(so), True)
        out["native_identical"] = bool(np.array_equal(tri_nat, h.tri[perm]) and np.array_equal(t_nat, h.t[perm])
                                       and np.array_equal(occ_nat, emb.occluded(pe, so, sd, st)))

    # where the primary rays' time goes: the hit rays alone (consecutive), and every ray reversed
    # (all miss the scene: the per-ray cost outside the BVH)
    hit = h.tri >= 0
    oh, dh = np.ascontiguousarray(o[hit]), np.ascontiguousarray(d[hit])
    dm = np.ascontiguousarray(-d)
    if native_exe:
        perm = tile_order(width, height, *TILES[emb.K])
        miss_bin = dump_rays(Path(work) / "miss.bin", o[perm], dm[perm], 1e37, False)
        hits_bin = dump_rays(Path(work) / "hitrays.bin", oh, dh, 1e37, False)
    out["primary_hit_rays"] = int(hit.sum())
    # incoherent rays (the effects' secondary rays): from the hit points, uniformly random directions
    rng = np.random.default_rng(16)
    oi = np.ascontiguousarray(o[hit] + d[hit] * (h.t[hit, None] * np.float32(0.999)), np.float32)
    di = rng.normal(size=oi.shape).astype(np.float32)
    di /= np.linalg.norm(di, axis=1, keepdims=True)
    if native_exe:
        inc_bin = dump_rays(Path(work) / "incoherent.bin", oi, di, 1e37, False)

    cores = threads or numba_threads()
    per_round = []
    for r in range(rounds):
        log(spec, f"{width}x{height}: round {r + 1}/{rounds}")
        row = {"primary": {}, "shadow": {}, "frames": {}}
        for K in widths:
            b, p = by_k[K], prep[K]
            b.trace(p, o, d, width=width)
            row["primary"][f"packets{K}"] = rates(n, timed(lambda: b.trace(p, o, d, width=width), repeats))
            row["shadow"][f"packets{K}"] = rates(len(so), timed(lambda: b.occluded(p, so, sd, st), repeats))
            if native_exe:
                nat = run_native(native_exe, emb.lib.path, scene_bin, rays_bin[K], K, repeats, threads)
                row["primary"][f"native{K}"] = {k: nat[k] for k in ("rays_per_s_best", "rays_per_s_median",
                                                                    "rays_per_cpu_s")}
                nat = run_native(native_exe, emb.lib.path, scene_bin, shadow_bin, K, repeats, threads)
                row["shadow"][f"native{K}"] = {k: nat[k] for k in ("rays_per_s_best", "rays_per_s_median",
                                                                   "rays_per_cpu_s")}
        if native_exe:  # a ray a call, as embreex calls Embree
            nat = run_native(native_exe, emb.lib.path, scene_bin, rays_bin[emb.K], 1, max(2, repeats // 3), threads)
            row["primary"]["native1"] = {k: nat[k] for k in ("rays_per_s_best", "rays_per_s_median", "rays_per_cpu_s")}
        row["primary"]["embreex"] = rates(n, timed(lambda: ref.trace(pr, o, d), max(2, repeats // 3)))
        row["anatomy"] = {
            "packets_miss": rates(n, timed(lambda: emb.trace(pe, o, dm, width=width), repeats)),
            "packets_hits": rates(len(oh), timed(lambda: emb.trace(pe, oh, dh), repeats)),
            "numba_miss": rates(n, timed(lambda: nb_be.trace(pn, o, dm), repeats)),
            "numba_hits": rates(len(oh), timed(lambda: nb_be.trace(pn, oh, dh), repeats)),
        }
        row["incoherent"] = {f"packets{K}": rates(len(oi), timed(lambda: by_k[K].trace(prep[K], oi, di), repeats))
                             for K in widths}
        if native_exe:
            for k in (1, *widths):
                nat = run_native(native_exe, emb.lib.path, scene_bin, inc_bin, k, repeats, threads)
                row["incoherent"][f"native{k}"] = {k_: nat[k_] for k_ in ("rays_per_s_best", "rays_per_s_median",
                                                                          "rays_per_cpu_s")}
            for name, path, k in (("native_miss", miss_bin, emb.K), ("native_hits", hits_bin, emb.K)):
                nat = run_native(native_exe, emb.lib.path, scene_bin, path, k, repeats, threads)
                row["anatomy"][name] = {k_: nat[k_] for k_ in ("rays_per_s_best", "rays_per_s_median", "rays_per_cpu_s")}
        nb_be.trace(pn, o, d)
        row["primary"]["numba"] = rates(n, timed(lambda: nb_be.trace(pn, o, d), repeats))
        others = [(f"embree-K{K}", by_k[K], prep[K]) for K in widths]  # the frame at each width
        for name, b, p in [("embree", emb, pe), ("embree-host-pipeline", host, ph), ("embree-embreex", ref, pr),
                           ("numba", nb_be, pn)] + others:
            b.render(p, cam, width, height)  # warm
            fr, cpu = [], []
            for _ in range(frames if name != "embree-embreex" else max(2, frames // 3)):
                c0 = time.process_time()
                fr.append(b.render(p, cam, width, height))
                cpu.append(time.process_time() - c0)
            ms = [f.timings["frame_ms"] for f in fr]
            # fps_cpu: the frame rate the process's CPU time allows on `cores` cores of its own (an
            # estimate for a loaded machine: it takes perfect scaling, and its own threads' contention)
            row["frames"][name] = {"fps_median": 1e3 / statistics.median(ms), "fps_best": 1e3 / min(ms),
                                   "frame_ms_median": statistics.median(ms), "cpu_ms_median": 1e3 * statistics.median(cpu),
                                   "fps_cpu": cores / statistics.median(cpu) if statistics.median(cpu) > 0 else None}
            for k in ("primary_ms", "shadow_ms"):
                if k in fr[0].timings:
                    row["frames"][name][k + "_median"] = statistics.median(f.timings[k] for f in fr)
        row["load_avg"] = os.getloadavg()[0]
        per_round.append(row)
    out["rounds"] = per_round
    out["summary"] = summarize(per_round, widths, emb.K, bool(native_exe))
    out["summary"]["frame_packet_width"] = emb.KF
    out["embree_path"] = emb.path
    for b in (emb, ref, nb_be, host, *by_k.values()):
        b.close()
    return out


def summarize(rows, widths, K, native: bool) -> dict:
    s = {"packet_width": K}

    def m(sec, name, key="rays_per_s_best"):
        return med([r[sec][name][key] for r in rows if name in r[sec]])

    def ratio(sec, a, b, key="rays_per_s_best"):
        return med([r[sec][a][key] / r[sec][b][key] for r in rows
                    if a in r[sec] and b in r[sec] and r[sec][a][key] and r[sec][b][key]])

    for sec in ("primary", "shadow"):
        for k in widths:
            s[f"{sec}_packets{k}_rays_per_s"] = m(sec, f"packets{k}")
            if native:
                s[f"{sec}_native{k}_rays_per_s"] = m(sec, f"native{k}")
                s[f"{sec}_packets{k}_of_native"] = ratio(sec, f"packets{k}", f"native{k}")
                s[f"{sec}_packets{k}_of_native_cpu"] = ratio(sec, f"packets{k}", f"native{k}", "rays_per_cpu_s")
    s["primary_embreex_rays_per_s"] = m("primary", "embreex")
    s["primary_numba_rays_per_s"] = m("primary", "numba")
    s["primary_packets_x_embreex"] = ratio("primary", f"packets{K}", "embreex")
    if native:
        s["primary_numba_of_native"] = ratio("primary", "numba", f"native{K}")
        s["primary_numba_of_native_cpu"] = ratio("primary", "numba", f"native{K}", "rays_per_cpu_s")
    if native:
        s["primary_native1_rays_per_s"] = m("primary", "native1")
        s["primary_embreex_of_native1"] = ratio("primary", "embreex", "native1")
        s[f"primary_native{K}_x_native1"] = ratio("primary", f"native{K}", "native1")
    for k in [f"packets{w}" for w in widths] + ([f"native{w}" for w in (1, *widths)] if native else []):
        s[f"incoherent_{k}_rays_per_s"] = m("incoherent", k)
        s[f"incoherent_{k}_rays_per_cpu_s"] = m("incoherent", k, "rays_per_cpu_s")
    for k in ("packets_miss", "packets_hits", "numba_miss", "numba_hits", "native_miss", "native_hits"):
        if all(k in r["anatomy"] for r in rows):
            s[f"anatomy_{k}_rays_per_s"] = m("anatomy", k)
            s[f"anatomy_{k}_rays_per_cpu_s"] = m("anatomy", k, "rays_per_cpu_s")
    for name in ("embree", "embree-host-pipeline", "embree-embreex", "numba"):
        s[f"frame_fps_{name}"] = med([r["frames"][name]["fps_median"] for r in rows])
    for k in widths:
        s[f"frame_fps_packets{k}"] = med([r["frames"][f"embree-K{k}"]["fps_median"] for r in rows])
        s[f"frame_fps_cpu_packets{k}"] = med([r["frames"][f"embree-K{k}"]["fps_cpu"] for r in rows])
    s["frame_fused_x_host_pipeline"] = med([r["frames"]["embree"]["fps_median"] /
                                            r["frames"]["embree-host-pipeline"]["fps_median"] for r in rows])
    for name in ("embree", "embree-embreex", "numba"):
        s[f"frame_fps_cpu_{name}"] = med([r["frames"][name]["fps_cpu"] for r in rows])
    s["frame_embree_x_embreex"] = med([r["frames"]["embree"]["fps_median"] / r["frames"]["embree-embreex"]["fps_median"]
                                       for r in rows])
    s["frame_embree_x_numba"] = med([r["frames"]["embree"]["fps_median"] / r["frames"]["numba"]["fps_median"]
                                     for r in rows])
    return s


def parse_cases(text):
    out = []
    for item in text.split(","):
        spec, _, res = item.strip().rpartition(":")
        w, _, h = res.partition("x")
        if not spec or not w.isdigit() or not h.isdigit():
            raise SystemExit(f"bad case '{item}': want scene:WIDTHxHEIGHT")
        out.append((spec, int(w), int(h)))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default="cow:1024x768", help="scene:WxH, comma separated")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--repeats", type=int, default=10, help="timed traces per measure and round")
    ap.add_argument("--frames", type=int, default=10, help="timed frames per backend and round")
    ap.add_argument("--widths", default="16,8,4", help="packet widths to time")
    ap.add_argument("--models", default=None)
    ap.add_argument("--threads", type=int, default=0, help="threads of every tracer (default: numba's, all cores)")
    ap.add_argument("--native-exe", default=None,
                    help="a built benchmarks/embree_native.c to use instead of compiling one (a host without a compiler)")
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    from rtbench.results import git_commit, machine_metadata, now

    widths = [int(k) for k in a.widths.split(",")]
    cases = parse_cases(a.cases)
    rep = {"command": " ".join(["python", "benchmarks/bench_cpu.py", *(argv if argv is not None else sys.argv[1:])]),
           "start": now(), "git": git_commit(), "machine": machine_metadata(), "load_start": os.getloadavg()[0],
           "cases": []}
    try:  # a shared checkout: which tracked files differed from the commit while this ran
        st = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT, capture_output=True,
                            text=True, timeout=10)
        rep["git"]["modified_files"] = [ln[3:] for ln in st.stdout.splitlines()] if st.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        pass
    try:
        flags = next(ln for ln in Path("/proc/cpuinfo").read_text(encoding="utf-8").splitlines() if ln.startswith("flags"))
        rep["machine"]["isa"] = [f for f in ("avx2", "avx512f", "avx512vl") if f" {f}" in flags]
    except (OSError, StopIteration):
        pass
    import numba

    if a.threads:
        numba.set_num_threads(a.threads)
    rep["threads"] = numba.get_num_threads()
    with tempfile.TemporaryDirectory() as work:
        exe, why = None, []
        if compiler() is not None:  # built here, from this tree's source
            try:
                exe = build_native(work)
            except RuntimeError as e:
                why.append(str(e))
        else:
            why.append("no C compiler (cc, gcc, clang or $CC)")
        if exe is None and a.native_exe:  # one built elsewhere (a host without a compiler)
            exe = Path(a.native_exe).resolve() if Path(a.native_exe).is_file() else None
            if exe is None:
                why.append(f"--native-exe {a.native_exe}: no such file")
        if exe is not None:
            try:  # it must run here (a binary built elsewhere may need a newer C library): its usage line
                r = subprocess.run([str(exe)], capture_output=True, text=True, timeout=30)
                ok, msg = r.returncode == 2 and "usage" in r.stderr, r.stderr.strip()[-300:]
            except OSError as e:
                ok, msg = False, str(e)
            if not ok:
                why.append(f"{exe} does not run here: {msg}")
                exe = None
        if exe is None:
            rep["native_unavailable"] = "; ".join(why)
            log("native reference unavailable:", rep["native_unavailable"])
        else:
            rep["native_exe"] = str(exe) if a.native_exe and str(exe) == str(Path(a.native_exe).resolve()) else "built here"
        for spec, w, h in cases:
            rep["cases"].append(bench_case(spec, w, h, a.rounds, a.repeats, a.frames, widths, exe, work, a.models,
                                           rep["threads"]))
    rep["end"] = now()
    rep["load_end"] = os.getloadavg()[0]
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(rep, indent=1) + "\n", encoding="utf-8")
    for c in rep["cases"]:
        print(f"{c['scene']} {c['width']}x{c['height']}: " + json.dumps(c["summary"], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
