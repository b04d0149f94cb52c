"""The multi-GPU run (issue 8): one frame split across 1, 2, 4, 8 GPUs (as many as there are) on the
cow and the bunny at 1920x1080 and 3840x2160, per-GPU and whole-frame times, the speed-up over
one GPU, and a check that every split image equals the one-GPU image byte for byte. Optionally
a sweep through Dask (one worker per GPU) checked against the same sweep in one process.
Everything goes into one JSON file with the machine's metadata.

The device machines have no Dask: carry its wheels (git-ignored folder .whl-dask, ~3 MB), made with
    pip download --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
        --platform manylinux_2_28_x86_64 --platform manylinux2014_x86_64 -d .whl-dask \
        dask distributed partd locket tblib tornado zict cloudpickle
and installed there with `pip install --no-index --no-deps --target /tmp/site-dask .whl-dask/*.whl`
(benchmarks/device.sh does this when the folder is carried).

    python3 benchmarks/multigpu_run.py --gpus all --out multigpu.json
    python3 benchmarks/multigpu_run.py --gpus 1 --dask-sweep a2-objects --out multigpu-1gpu.json
    python3 benchmarks/multigpu_run.py --fake 2 --resolutions 64x48 --out /tmp/t.json   # CPU, no GPU

Times: ``frame_ms`` is the whole frame, wall clock (dispatch to every GPU, kernels, downloads,
assembly); ``device_frame_ms_max`` the slowest GPU's own kernel time. Speed-ups divide the one-GPU
figure (the first --configs entry, by default one band of equal height) by the N-GPU figure,
medians over the timed frames. ``adaptive`` cuts each frame into bands of equal cost from the
previous frame's band times (the warm-up frames give the first times).
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT / "src") not in sys.path:  # run as a plain script from a checkout
    sys.path.insert(0, str(ROOT / "src"))

from rtbench.core.errors import RtbenchError  # noqa: E402

COUNTS = (1, 2, 4, 8)
SAME = ["experiment", "backend", "scene", "triangles", "width", "height", "block", "repeat", "rays",
        "nodes_visited", "tris_tested", "hits", "shadow_rays"]


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--gpus", default="all", help="the most GPUs to use: N or all (runs 1, 2, 4, 8 up to it)")
    p.add_argument("--backends", default="cuda,cuda-thesis", help="comma-separated CUDA backends (unavailable ones skipped)")
    p.add_argument("--scenes", default="cow,stanford-bunny")
    p.add_argument("--resolutions", default="1920x1080,3840x2160")
    p.add_argument("--configs", default="static:1,static:4,adaptive:1",
                   help="comma-separated BALANCE:BANDS_PER_GPU (balance: static or adaptive)")
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--repeats", type=int, default=10)
    p.add_argument("--models", default=None)
    p.add_argument("--fake", type=int, default=0, metavar="N",
                   help="no GPU: fake N devices on the numba backend (tests the script, times mean nothing)")
    p.add_argument("--dask-sweep", default=None, metavar="EXPERIMENT",
                   help="also run EXPERIMENT --quick through Dask and in one process, and compare")
    p.add_argument("--dask-repeats", type=int, default=3)
    p.add_argument("--scheduler", default="local", help="Dask scheduler for the sweep: local or an address")
    p.add_argument("--out", required=True, help="the JSON file to write")
    return p.parse_args(argv)


def _res(s):
    try:
        w, h = (int(v) for v in s.lower().split("x"))
    except ValueError:
        raise RtbenchError(f"resolution '{s}' is not WxH") from None
    return w, h


def _list(s):
    return [x.strip() for x in s.split(",") if x.strip()]


def _configs(s):
    """"static:1,adaptive:1" -> [("static", 1), ("adaptive", 1)]; the first is the baseline."""
    from rtbench.multigpu import BALANCE

    out = []
    for item in _list(s):
        balance, _, per = item.partition(":")
        if balance not in BALANCE or not per.isdigit() or int(per) < 1:
            raise RtbenchError(f"--configs item '{item}' is not BALANCE:N ({' or '.join(BALANCE)}, N >= 1)")
        out.append((balance, int(per)))
    if not out:
        raise RtbenchError("--configs is empty")
    return out


def _med(xs):
    return statistics.median(xs) if xs else None


def counts_up_to(n: int) -> list[int]:
    out = [c for c in COUNTS if c <= n]
    return out + ([n] if n not in out else [])


def metadata(argv, n_devices, fake) -> dict:
    from rtbench import results

    meta = {"script": "benchmarks/multigpu_run.py", "command": " ".join(["multigpu_run.py", *argv]),
            "start": results.now(), "machine": results.machine_metadata(), "versions": results._versions(),
            "git": results.git_commit(), "fake_devices": bool(fake), "gpus": []}
    from importlib.metadata import PackageNotFoundError, version

    for pkg in ("dask", "distributed", "dask-cuda"):
        try:
            meta["versions"][pkg] = version(pkg)
        except PackageNotFoundError:
            pass
    if not fake:
        from rtbench.tracers.cuda import device_info

        meta["gpus"] = [device_info(i) for i in range(n_devices)]
    return meta


def _free_gpu():
    import gc

    gc.collect()
    cp = sys.modules.get("cupy")
    if cp is not None:
        for i in range(cp.cuda.runtime.getDeviceCount()):
            with cp.cuda.Device(i):
                cp.get_default_memory_pool().free_all_blocks()


def _time_plain(backend, prep, cam, w, h, warmup, repeats):
    for _ in range(warmup):
        backend.render(prep, cam, w, h)
    frames = [backend.render(prep, cam, w, h) for _ in range(max(1, repeats))]
    return frames[-1], {
        "frame_ms": _med([f.timings["frame_ms"] for f in frames]),
        "end_to_end_ms": _med([f.timings.get("end_to_end_ms", f.timings["frame_ms"]) for f in frames]),
    }


def _time_split(r, cam, w, h, warmup, repeats):
    for _ in range(warmup):
        r.render(cam, w, h)
    frames = [r.render(cam, w, h) for _ in range(max(1, repeats))]
    last = frames[-1]
    devices = []
    for j, d in enumerate(last.devices):
        per = [f.devices[j] for f in frames]
        devices.append({"device": d["device"], "bands": d["bands"], "rows": d["rows"], "rays": d["rays"],
                        "frame_ms": _med([p.get("frame_ms", 0.0) for p in per]),
                        "wall_ms": _med([p["wall_ms"] for p in per])})
    return last, {
        "frame_ms": _med([f.timings["frame_ms"] for f in frames]),
        "frame_ms_all": [f.timings["frame_ms"] for f in frames],
        "device_frame_ms_max": _med([f.timings["device_frame_ms_max"] for f in frames]),
        "device_frame_ms_sum": _med([f.timings["device_frame_ms_sum"] for f in frames]),
        "devices": devices,
    }


def split_runs(args, n_max, backends, log) -> list[dict]:
    from rtbench import tracers
    from rtbench import multigpu
    from rtbench.core.bvh import build
    from rtbench.core.camera import frame
    from rtbench.core.scenes import load_scene

    rows = []
    res = [_res(r) for r in _list(args.resolutions)]
    configs = _configs(args.configs)
    options = {"count": False}  # no counting launch inside timed frames
    for name in backends:
        for spec in _list(args.scenes):
            scene = load_scene(spec, args.models)
            bvh = build(scene)
            base = {"backend": name, "scene": scene.name, "triangles": scene.n_triangles}
            # The one-device reference: the backend itself, no split machinery.
            plain_b = tracers.get(name)
            plain_b.set_options(**options)
            plain_p = plain_b.prepare(scene, bvh=bvh)
            ref = {}
            for w, h in res:
                cam = frame(scene, w, h)
                fr, t = _time_plain(plain_b, plain_p, cam, w, h, args.warmup, args.repeats)
                ref[(w, h)] = {"image": fr.image.tobytes(), **t}
                rows.append({**base, "width": w, "height": h, "gpus": 1, "mode": "plain", **t, "rays": fr.rays,
                             "image_sha256": hashlib.sha256(fr.image.tobytes()).hexdigest()})
                log(f"{name} {scene.name} {w}x{h} plain: {t['frame_ms']:.3f} ms kernel, {t['end_to_end_ms']:.3f} ms end to end")
            plain_b.close()
            del plain_p
            one = {}
            for n in counts_up_to(n_max):
                try:
                    r = multigpu.SplitRenderer(name, scene, n, bvh=bvh, fake=bool(args.fake), options=options)
                except RtbenchError as e:
                    rows.append({**base, "gpus": n, "mode": "split", "error": str(e)})
                    log(f"{name} {scene.name} on {n}: {e}")
                    continue
                with r:
                    for w, h in res:
                        cam = frame(scene, w, h)
                        for balance, per in configs:
                            r.bands_per_device, r.balance = per, balance
                            row = {**base, "width": w, "height": h, "gpus": n, "balance": balance,
                                   "bands_per_gpu": per, "mode": "split"}
                            try:
                                fr, t = _time_split(r, cam, w, h, args.warmup, args.repeats)
                            except RtbenchError as e:
                                rows.append({**row, "error": str(e)})
                                log(f"{name} {scene.name} {w}x{h} on {n}, {balance}:{per}: {e}")
                                continue
                            if n == 1 and (balance, per) == configs[0]:
                                one[(w, h)] = t
                            b1 = one.get((w, h), {})
                            row.update(t, rays=fr.rays, prepare=r.prepare_timings,
                                       image_sha256=hashlib.sha256(fr.image.tobytes()).hexdigest(),
                                       identical_to_one_gpu=fr.image.tobytes() == ref[(w, h)]["image"],
                                       speedup=multigpu.speedup(b1.get("frame_ms"), t["frame_ms"]),
                                       kernel_speedup=multigpu.speedup(b1.get("device_frame_ms_max"),
                                                                       t["device_frame_ms_max"]))
                            row["efficiency"] = None if row["speedup"] is None else row["speedup"] / n
                            rows.append(row)
                            sp = row["speedup"]
                            log(f"{name} {scene.name} {w}x{h} on {n} GPU(s), {balance}, {per} band(s) each: "
                                f"{t['frame_ms']:.3f} ms/frame, slowest GPU {t['device_frame_ms_max']:.3f} ms, "
                                f"speed-up {'?' if sp is None else f'{sp:.2f}'}, "
                                f"{'identical' if row['identical_to_one_gpu'] else 'IMAGE DIFFERS'}")
                _free_gpu()
    return rows


def dask_sweep(args, backend, log) -> dict:
    from rtbench import distributed as dist

    why = dist.unavailable()
    if why:
        return {"skipped": why}
    import pandas as pd

    from rtbench import results, runner

    exp = args.dask_sweep
    cells, notes = runner.plan([exp], [backend], quick=True, repeats=args.dask_repeats, models_dir=args.models)
    if not cells:
        return {"experiment": exp, "backend": backend, "skipped": "; ".join(notes) or "no cells"}
    with tempfile.TemporaryDirectory(prefix="rtbench-dask-") as tmp:
        one, many = Path(tmp) / "one", Path(tmp) / "dask"
        t0 = time.perf_counter()
        s = runner.run([exp], one, backends=backend, quick=True, repeats=args.dask_repeats, models_dir=args.models,
                       argv=["multigpu_run.py"], stream=io.StringIO())
        one_s = time.perf_counter() - t0
        results.write_tables(one)  # the runner only measures: samples.csv and summary.csv from its cells
        (many / "cells").mkdir(parents=True)
        t0 = time.perf_counter()
        prog = runner.Progress(cells, io.StringIO())
        failures, info = dist.run_runner_cells(cells, many, prog, models_dir=args.models, scheduler=args.scheduler)
        many_s = time.perf_counter() - t0
        results.write_tables(many)
        a, b = pd.read_csv(one / "samples.csv"), pd.read_csv(many / "samples.csv")
        same = bool(len(a) == len(b) and a[SAME].equals(b[SAME]))
        seen = {json.dumps(results.read_json(f).get("worker"), sort_keys=True) for f in (many / "cells").glob("*.json")}
        workers = [json.loads(w) for w in sorted(seen)]
        sa, sb = pd.read_csv(one / "summary.csv"), pd.read_csv(many / "summary.csv")
        keep = ["backend", "scene", "width", "height", "block", "frame_ms_median"]
        cmp = sa[[c for c in keep if c in sa]].merge(sb[[c for c in keep if c in sb]],
                                                     on=[c for c in keep[:-1] if c in sa], suffixes=("_one", "_dask"))
    log(f"Dask sweep {exp} on {backend}: {len(cells)} cells, {info}, same table as one process: {same}")
    return {"experiment": exp, "quick": True, "backend": backend, "cells": len(cells), "cluster": info,
            "workers_seen": workers, "one_process_s": one_s, "dask_s": many_s,
            "one_process_failures": s["failures"], "dask_failures": failures,
            "same_table_as_one_process": same, "compared_columns": SAME,
            "frame_ms_median": cmp.astype(object).where(cmp.notna(), None).to_dict(orient="records")}


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parse_args(argv)
    try:
        from rtbench import multigpu, results

        if args.fake:
            if args.fake < 1:
                raise RtbenchError(f"--fake must be at least 1, got {args.fake}")
            n_max, backends = (args.fake if args.gpus == "all" else multigpu.parse_gpus(args.gpus, args.fake)), ["numba"]
        else:
            from rtbench import tracers
            n_max = multigpu.parse_gpus(args.gpus, multigpu.gpu_count())
            backends = [b for b in _list(args.backends) if tracers.availability(b) is None]
            if not backends:
                raise RtbenchError(f"none of {args.backends} can run here: "
                                   + "; ".join(f"{b}: {tracers.availability(b)}" for b in _list(args.backends)))
        log = lambda s: print(s, flush=True)  # noqa: E731
        doc = metadata(argv, n_max, args.fake)
        doc["runs"] = split_runs(args, n_max, backends, log)
        if args.dask_sweep:
            doc["dask_sweep"] = dask_sweep(args, backends[0], log)
        doc["end"] = results.now()
        doc["all_identical"] = all(r.get("identical_to_one_gpu", True) for r in doc["runs"])
        results.write_json(args.out, doc)
        print(f"{args.out}: {len(doc['runs'])} runs, images identical to one GPU: {doc['all_identical']}")
        return 0 if doc["all_identical"] else 1
    except RtbenchError as e:
        print(f"multigpu_run: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
