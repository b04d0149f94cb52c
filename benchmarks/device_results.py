"""Put what a GPU call brought back under results/, each run with its README (GPU, driver,
versions, commit, command, caveats), so that every figure quoted can be traced to its run.

    python benchmarks/device_results.py /work/.device/N/runs.tar.gz [...more files]

Each argument is a file from the device's $OUT: a tarball of run folders (benchmarks/gpu_runs.sh's
runs.tar.gz, or any .tgz holding folders named after a run in RUNS), gpu_race.json,
gpu_prepare.json (given as NAME=PATH to name its file), or a roofline tarball (roof/). A run folder
replaces the one of its name under results/. The README of each is written from its metadata; the
caveats are the fixed text of RUNS below (what the run is and is not), never a figure.
"""

from __future__ import annotations

import argparse
import gzip
import json
import shutil
import sys
import tarfile
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

OPTIX = ("The H100 and H200 have no RT cores: OptiX runs its software traversal there, so ratios against "
         "`optix` here are not ratios against RT-core hardware.")
# results/NAME: (what it is, how it was made, caveats)
RUNS = {
    "gpu-headline": ("The thesis's cow and sphere frames on every backend, GPU and CPU on one machine.",
                     "bash benchmarks/gpu_runs.sh headline",
                     [OPTIX, "`embree` and `numba` use the 16 host cores of the same machine; their frame is the "
                             "host pipeline's (rays, trace, shading), the GPU backends' frames are GPU time."]),
    "gpu-peers": ("The GPU backends side by side: full frames, primary rays alone, shadow rays alone.",
                  "bash benchmarks/gpu_runs.sh peers", [OPTIX]),
    "gpu-effects": ("Chapter 2's effects on every GPU backend, every cell, with the race by ray type "
                    "(table_race.csv, effects_race.csv) beside cuda's megakernel frame.",
                    "bash benchmarks/gpu_runs.sh effects",
                    [OPTIX, "`fps` is each backend's frame through the one device pipeline; cuda's megakernel "
                            "(`fps_mega`) is rtbench's own best frame and never a peer ratio."]),
    "gpu-race": ("Traversal engines on identical rays, by ray type (gpu_race.json): every backend traces "
                 "the same device ray sets in place, GPU time by each one's CUDA events.",
                 "bash benchmarks/gpu_runs.sh race", [OPTIX]),
    "gpu-big-scenes": ("Scenes of real size: the bunny grid to 153M triangles with the GPU builders; "
                       "time to first frame (prepare + the first image on the host) per backend.",
                       "bash benchmarks/gpu_runs.sh big",
                       [OPTIX, "Every builder's row starts from emptied GPU memory pools, as a user's first render of "
                               "the scene does; a backend's start-up, once a process (CUDA context, kernels, `cuda`'s "
                               "pinned staging buffers: `warm_up_ms` in metadata.json's backend_info), is not in `ttff_ms`.",
                        "`memory-bound/` is a run of its own (`benchmarks/gpu_roofline.py --sweep`), kept when this "
                        "run is remade: its GPU is the one its table names."]),
    "gpu-prepare": ("cuda's prepare with its GPU LBVH, from a loaded scene to its first frame, cold and warm, "
                    "with the GPU collapse checked against the host's (bytes and hits).",
                    "bash benchmarks/gpu_runs.sh prepare", []),
    "gpu-roofline": ("Nsight Compute over the four headline frames of `cuda`: limits.csv (registers, "
                     "occupancy and its limiter, warp efficiency, stalls), roofline.csv and roofline.png.",
                     "bash benchmarks/gpu_runs.sh roofline",
                     ["Profiled frames run under ncu's replay: their times are ncu's, not the timed runs'."]),
    "gpu-levers": ("cuda's levers (the wavefront) beside the "
                   "four headline frames and the trace kernel's ray sets, against their goals: levers.csv "
                   "(median, IQR, goal met, ratio to the baseline), levers.json (every sample, the checks).",
                   "bash benchmarks/gpu_runs.sh levers",
                   ["One process, the same rays for every variant, interleaved rounds; a variant is timed only "
                    "once its output equals the baseline's (the baseline's against Embree).",
                    "A lever the measured build lacks reads `unavailable`: its row is no measurement.",
                    "The wavefront's frame times include its host launch gaps and the image's download; "
                    "its per-ray-type trace times are each launch alone."]),
}


def _meta_of(folder: Path) -> dict:
    """The run's own record: its metadata.json, else the JSON a benchmark script wrote (in the
    folder or one below it: gpu_prepare.json of each step, a profiled frame's target.json)."""
    for name in ("metadata.json", "gpu_race.json", "gpu_prepare.json", "levers.json", "target.json"):
        for p in [folder / name, *sorted(folder.glob(f"*/{name}")), *sorted(folder.glob(f"*/*/{name}"))]:
            if p.is_file():
                try:
                    return json.loads(p.read_text(encoding="utf-8"))
                except ValueError:
                    pass
    return {}


def _find(d, *keys):
    """The first value of any of ``keys`` anywhere in ``d`` (nested dicts)."""
    if isinstance(d, dict):
        for k in keys:
            if d.get(k) not in (None, "", {}):
                return d[k]
        for v in d.values():
            got = _find(v, *keys)
            if got is not None:
                return got
    return None


def readme(name: str, folder: Path, extra_meta: dict | None = None) -> str:
    what, how, caveats = RUNS[name]
    m = {**_meta_of(folder), **(extra_meta or {})}
    gpu = _find(m, "gpu") or "?"
    if isinstance(gpu, dict):
        gpu = gpu.get("gpu") or gpu.get("name") or "?"
    driver = _find(m, "nvidia_driver", "driver_version") or "?"
    commit = _find(m.get("git") or {}, "commit") or _find(m, "commit") or "?"
    vers = m.get("versions") or {}
    keep = ("python", "rtbench", "numpy", "numba", "cupy", "embreex", "warp-lang", "mitsuba", "drjit")
    v = ", ".join(f"{k} {vers[k]}" for k in keep if isinstance(vers, dict) and vers.get(k))
    cmd = m.get("command") or how
    cpu = _find(m, "cpu")  # the machine's CPU where the run recorded it (a label would repeat the GPU)
    if isinstance(cpu, dict):
        cpu = cpu.get("model") or cpu.get("name")
    lines = [f"# {name}", "", what, "",
             f"- GPU: {gpu} (driver {driver})" + (f"; CPU: {cpu}" if cpu else ""),
             f"- Commit: {commit}", f"- Versions: {v or 'see the JSON'}",
             f"- Made by: `{how}` (in it: `{cmd}`)" if cmd != how else f"- Made by: `{how}`"]
    lines += [f"- {c}" for c in caveats]
    return "\n".join(lines) + "\n"


def place(name: str, src: Path) -> Path:
    """src's files replace results/<name>'s; a folder of it that src does not bring stays (a run
    of its own kept inside, e.g. gpu-big-scenes/memory-bound)."""
    dest = ROOT / "results" / name
    kept = False
    if dest.exists():
        for p in dest.iterdir():
            if p.is_dir() and not (src / p.name).exists():
                kept = True
                continue
            shutil.rmtree(p) if p.is_dir() else p.unlink()
    shutil.copytree(src, dest, dirs_exist_ok=True)
    if kept and (dest / "metadata.json").is_file():  # a kind's tables of the kept run (memory-bound's)
        if str(ROOT / "src") not in sys.path:  # run as a plain script from a checkout
            sys.path.insert(0, str(ROOT / "src"))
        from rtbench import outputs

        figures = (dest / "figures").exists()
        outputs.make(dest)
        if not figures:  # a compacted run comes without its images
            shutil.rmtree(dest / "figures", ignore_errors=True)
    return dest


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="+", help="files from the device's $OUT (NAME=PATH for a JSON of run NAME)")
    a = ap.parse_args(argv)
    for spec in a.files:
        name, _, path = spec.rpartition("=") if "=" in spec else ("", "", spec)
        p = Path(path)
        if not p.is_file():
            print(f"device_results: {p}: not a file", file=sys.stderr)
            return 2
        if p.suffix == ".json":
            name = name or {"gpu_race.json": "gpu-race"}.get(p.name, "")
            if name not in RUNS:
                print(f"device_results: {p}: name its run (NAME={p}, NAME one of {', '.join(RUNS)})", file=sys.stderr)
                return 2
            dest = ROOT / "results" / name
            dest.mkdir(parents=True, exist_ok=True)
            # several calls' JSON of one run (gpu_prepare.json of each step) keep their call's folder name
            out = dest / (p.name if name == "gpu-race" else f"{p.stem}-{p.parent.name}{p.suffix}")
            shutil.copy(p, out)
            (dest / "README.md").write_text(readme(name, dest, json.loads(out.read_text(encoding="utf-8"))),
                                            encoding="utf-8")
            print(f"results/{name}/{out.name}")
            continue
        with tempfile.TemporaryDirectory() as tmp, tarfile.open(p) as tar:
            tar.extractall(tmp, filter="data")
            for d in sorted(Path(tmp).iterdir()):
                key = "gpu-roofline" if d.name == "roof" else d.name
                if d.is_dir() and key in RUNS:
                    dest = place(key, d)
                    for heat in dest.glob("memory-bound/raw/*/heat.npz"):  # the sweep reads no heat map
                        heat.unlink()
                    for big in dest.glob("raw/*/ncu_*"):  # ncu's exports and logs: kept gzipped
                        if big.suffix in (".csv", ".txt") and big.stat().st_size > 200_000:
                            with big.open("rb") as f, gzip.open(f"{big}.gz", "wb") as g:
                                shutil.copyfileobj(f, g)
                            big.unlink()
                    (dest / "README.md").write_text(readme(key, dest), encoding="utf-8")
                    print(f"results/{key}/")
                elif d.name == "gpu_race.json":
                    main([str(d)])
    return 0


if __name__ == "__main__":
    sys.exit(main())
