"""Profiling like the thesis's section 5.3: Nsight Compute (`ncu`) on a CUDA backend's frame
kernels, parsed into tidy tables.

The thesis (Figures 5.5-5.7, chapter 6) asked four questions of its kernel: which floating-point
operations and how many GFLOP/s against the GPU's peak; why warps stall (memory dependency first,
execution dependency second); which arithmetic instructions run (few FP, many integer shifts and
adds); and whether float3 data padded to float4 is fetched anyway. Each question is one tidy table
here, one row per (backend, kernel, item), plus a per-kernel table of occupancy, registers,
throughput against peak, cache hit rates and bytes per ray.

Layout of a profile folder (``rtbench profile --out DIR``)::

    DIR/raw/<backend>/ncu_raw.csv      ncu --page raw (one row per profiled kernel)
    DIR/raw/<backend>/ncu_source.csv   ncu --page source --print-source sass (opcode mix), if any
    DIR/raw/<backend>/target.json      what was rendered: rays, counters, device facts
    DIR/raw/<backend>/heat.npz         per-pixel nodes visited + triangles tested
    DIR/kernels.csv flops.csv stalls.csv instructions.csv bytes_per_ray.csv   the tidy tables

The tidy tables are a pure function of ``raw/`` (``build_tables``), so a profile captured on a GPU
machine is re-parsed anywhere, and the parser is tested on stored ncu output.
"""

from __future__ import annotations

import csv
import functools
import io
import json
import math
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

from .core.errors import RtbenchError

ROOT = Path(__file__).resolve().parents[1]
TARGET = ROOT / "scripts" / "profile_target.py"
NAN = float("nan")

# Added to --set full; names ncu does not know on this GPU are dropped before the run
# (query_metrics), since one unknown name fails the whole profile.
EXTRA_METRICS = [
    "gpu__time_duration.sum",
    "sm__cycles_elapsed.avg.per_second",
    "launch__registers_per_thread",
    "launch__block_size",
    "launch__grid_size",
    "sm__warps_active.avg.pct_of_peak_sustained_active",
    "sm__maximum_warps_per_active_cycle_pct",
    "sm__throughput.avg.pct_of_peak_sustained_elapsed",
    "gpu__compute_memory_throughput.avg.pct_of_peak_sustained_elapsed",
    "dram__throughput.avg.pct_of_peak_sustained_elapsed",
    "dram__bytes_read.sum",
    "dram__bytes_write.sum",
    "lts__t_bytes.sum",
    "lts__t_sectors_srcunit_tex_op_read.sum",
    "lts__t_sector_hit_rate.pct",
    "l1tex__t_bytes.sum",
    "l1tex__t_sector_hit_rate.pct",
    "l1tex__t_sectors_pipe_lsu_mem_global_op_ld.sum",
    "l1tex__t_requests_pipe_lsu_mem_global_op_ld.sum",
    "l1tex__t_sectors_pipe_lsu_mem_local_op_ld.sum",
    "l1tex__t_sectors_pipe_tex_mem_texture.sum",
    "l1tex__t_requests_pipe_tex_mem_texture.sum",
    "smsp__inst_executed.sum",
    "smsp__thread_inst_executed.sum",
    "sm__inst_executed.avg.per_cycle_active",
] + [f"smsp__sass_thread_inst_executed_op_{p}{k}_pred_on.sum" for p in "fdh" for k in ("add", "mul", "fma")] + [
    f"smsp__sass_thread_inst_executed_op_{c}_pred_on.sum"
    for c in ("fp32", "fp64", "fp16", "integer", "bit", "conversion", "control", "memory", "misc",
              "inter_thread_communication", "uniform")
]

# Instruction-level (SASS-patching) metrics: not listed by --query-metrics, so asked for in a first
# attempt only; opcodes with modifiers tell IMAD.SHL (a shift) from IMAD (a multiply-add).
SASS_METRICS = ["sass__inst_executed_per_opcode", "sass__inst_executed_per_opcode_with_modifier_all"]

# Warp stall reasons, and the names the thesis's Nsight (Pascal era) gave them.
THESIS_STALL = {
    "long_scoreboard": "memory dependency",
    "wait": "execution dependency",
    "short_scoreboard": "execution dependency",
    "no_instruction": "instruction fetch",
    "imc_miss": "constant memory dependency",
    "barrier": "synchronization",
    "membar": "synchronization",
    "lg_throttle": "memory throttle",
    "drain": "memory throttle",
    "mio_throttle": "pipe busy",
    "math_pipe_throttle": "pipe busy",
    "tex_throttle": "texture",
    "not_selected": "not selected",
    "selected": "issued (not a stall)",
    "branch_resolving": "other",
    "dispatch_stall": "other",
    "misc": "other",
    "sleeping": "other",
}
# Families of stall metrics, best first: PC sampling counts, then the per-issue ratios.
_STALL_FAMILIES = [
    ("pcsamp", re.compile(r"^smsp__pcsamp_warps_issue_stalled_([a-z_]+?)(?:\.\w+)?$")),
    ("per_issue_active", re.compile(r"^smsp__average_warps?_issue_stalled_([a-z_]+?)_per_issue_active(?:\.\w+)?$")),
    ("warp_latency", re.compile(r"^smsp__average_warp_latency_issue_stalled_([a-z_]+?)(?:\.\w+)?$")),
    ("per_warp_active", re.compile(r"^smsp__warp_issue_stalled_([a-z_]+?)_per_warp_active(?:\.\w+)?$")),
    ("cumulative", re.compile(r"^smsp__warps_issue_stalled_([a-z_]+?)(?:\.\w+)?$")),
]

PRECISION = {"f": "fp32", "d": "fp64", "h": "fp16"}
_ID_COLUMNS = ("ID", "Process ID", "Process Name", "Host Name", "Kernel Name", "Function Name", "Context",
               "Stream", "Block Size", "Grid Size", "Device", "CC")
_NUMBER = re.compile(r"^[+-]?(\d{1,3}(,\d{3})+|\d+)(\.\d*)?([eE][+-]?\d+)?$")


# ---------------------------------------------------------------------------- running ncu

def find_ncu() -> str:
    """The ncu executable ($RTBENCH_NCU, else PATH, else the CUDA toolkit's), or a one-line error."""
    cand = os.environ.get("RTBENCH_NCU") or shutil.which("ncu")
    if not cand:
        for base in (os.environ.get("CUDA_HOME"), "/usr/local/cuda"):
            if base and (Path(base) / "bin" / "ncu").is_file():
                cand = str(Path(base) / "bin" / "ncu")
                break
    if not cand or not Path(cand).exists() and not shutil.which(cand):
        raise RtbenchError("Nsight Compute (ncu) not found: install it or put it on PATH "
                           "(or set RTBENCH_NCU); `rtbench profile --heatmap-only` works without it")
    return cand


def check_profilable(backend_name: str) -> None:
    """Raises a one-line RtbenchError unless backend_name is a GPU backend that runs here."""
    from rtbench import tracers
    why = tracers.availability(backend_name)
    if why is not None:
        raise RtbenchError(f"cannot profile '{backend_name}': {why}")
    b = tracers.get(backend_name)
    kind = b.kind
    b.close()
    if kind != "gpu":
        raise RtbenchError(f"cannot profile '{backend_name}' with ncu: it is a CPU backend "
                           "(use --heatmap-only for its heat map)")


def ncu_version(ncu: str) -> str:
    try:
        out = subprocess.run([ncu, "--version"], capture_output=True, text=True, encoding="utf-8", errors="replace", timeout=60).stdout
    except (OSError, subprocess.TimeoutExpired):
        return "?"
    lines = [ln for ln in out.splitlines() if ln.strip()]
    return lines[-1].strip() if lines else "?"


def parse_query_metrics(text: str) -> set[str]:
    """Base metric names from ``ncu --query-metrics`` (the first word of each table row)."""
    names = set()
    for line in text.splitlines():
        m = re.match(r"^\s*([a-z0-9]+__[A-Za-z0-9_]+)\b", line)
        if m:
            names.add(m.group(1))
    return names


@functools.lru_cache(maxsize=None)
def query_metrics(ncu: str) -> set[str] | None:
    try:
        r = subprocess.run([ncu, "--query-metrics"], capture_output=True, text=True, encoding="utf-8", errors="replace", timeout=300)
    except (OSError, subprocess.TimeoutExpired):
        return None
    names = parse_query_metrics(r.stdout)
    return names or None


def usable_metrics(wanted, known: set[str] | None) -> list[str]:
    """The wanted metrics ncu knows (base name before the first '.'); all of them when unknown."""
    if not known:
        return list(wanted)
    return [m for m in wanted if m.split(".")[0] in known]


def _run(cmd, log, timeout):
    log.write("$ " + " ".join(map(str, cmd)) + "\n")
    log.flush()
    try:
        r = subprocess.run(list(map(str, cmd)), capture_output=True, text=True, encoding="utf-8", errors="replace", timeout=timeout)
    except subprocess.TimeoutExpired:
        raise RtbenchError(f"ncu took longer than {timeout} s") from None
    log.write(r.stdout + r.stderr + f"[exit {r.returncode}]\n")
    log.flush()
    return r


def _ncu_error(r) -> str:
    lines = [ln.strip() for ln in (r.stdout + "\n" + r.stderr).splitlines()]
    errs = [ln for ln in lines if "ERR" in ln or "error" in ln.lower()]
    return (errs or [ln for ln in lines if ln] or [f"exit {r.returncode}"])[-1][:300]


def profile_backend(backend: str, scene: str, width: int, height: int, raw_dir, *, builder="binned",
                    models=None, warmup=2, frames=1, kernel_regex=None, clock_control="none",
                    section_set="full", launch_skip=None, launch_count=None, timeout=540,
                    keep_report=False) -> Path:
    """Runs ncu on the frames of scripts/profile_target.py and stores raw/<backend>/; returns it.
    The binary report (for the Nsight Compute GUI) is kept as raw/<backend>/profile.ncu-rep only
    with ``keep_report``: it is large, and every table comes from the CSV exports."""
    import tempfile

    with tempfile.TemporaryDirectory(prefix="rtbench-ncu-") as tmp:
        return _profile_backend(backend, scene, width, height, raw_dir, Path(tmp) / "profile.ncu-rep",
                                builder=builder, models=models, warmup=warmup, frames=frames,
                                kernel_regex=kernel_regex, clock_control=clock_control,
                                section_set=section_set, launch_skip=launch_skip, launch_count=launch_count,
                                timeout=timeout, keep_report=keep_report)


def _profile_backend(backend, scene, width, height, raw_dir, rep, *, builder, models, warmup, frames,
                     kernel_regex, clock_control, section_set, launch_skip, launch_count, timeout, keep_report):
    ncu = find_ncu()
    check_profilable(backend)
    raw = Path(raw_dir)
    raw.mkdir(parents=True, exist_ok=True)
    for stale in ("ncu_raw.csv", "ncu_instances.csv", "ncu_source.csv", "ncu_details.csv", "target.json", "heat.npz",
                  "profile.ncu-rep", "ncu_instances.csv.gz", "ncu_source.csv.gz", "ncu_log.txt.gz"):
        (raw / stale).unlink(missing_ok=True)
    target = [sys.executable, TARGET, "--scene", scene, "--backend", backend, "--width", width,
              "--height", height, "--builder", builder, "--warmup", warmup, "--frames", frames,
              "--meta", raw / "target.json", "--heat", raw / "heat.npz"]
    if models:
        target += ["--models", models]
    with open(raw / "ncu_log.txt", "w", encoding="utf-8") as log:
        extras = usable_metrics(EXTRA_METRICS, query_metrics(ncu))
        # Default: every kernel between cudaProfilerStart/Stop. With launch_skip/launch_count the
        # whole run is watched and ncu counts launches itself (for a target that can't mark a range).
        by_count = launch_skip is not None or launch_count is not None
        base = [ncu, "--set", section_set, "--profile-from-start", "on" if by_count else "off",
                "--target-processes", "all", "--clock-control", clock_control,
                "--export", rep.with_suffix(""), "--force-overwrite"]
        if kernel_regex:
            base += ["--kernel-name", f"regex:{kernel_regex}"]
        if launch_skip is not None:
            base += ["--launch-skip", launch_skip]
        if launch_count is not None:
            base += ["--launch-count", launch_count]
        # One unknown metric fails the whole run: fall back to fewer extras, then the set alone.
        for attempt in (extras + SASS_METRICS, extras, []):
            r = _run(base + (["--metrics", ",".join(attempt)] if attempt else []) + target, log, timeout)
            # ncu may name an unknown metric and still exit 0, without a report: try again then.
            if (r.returncode == 0 and rep.exists()) or "profile_target: error" in r.stderr:
                break
            if "No kernels were profiled" in r.stdout + r.stderr and "ERR" not in r.stdout + r.stderr:
                break
        if "profile_target: error" in r.stderr:
            raise RtbenchError(r.stderr.split("profile_target: error: ", 1)[1].splitlines()[0])
        if r.returncode == 0 and not rep.exists() and "No kernels were profiled" in r.stdout + r.stderr:
            hint = ("no kernel in the frame matched --kernel" if kernel_regex or by_count else
                    "the profiler range was not seen; try --kernel NAME --launch-skip N --launch-count 1")
            raise RtbenchError(f"ncu profiled no kernel of {backend}: {hint} (log: {raw / 'ncu_log.txt'})")
        if r.returncode != 0 or not rep.exists():
            raise RtbenchError(f"ncu failed on {backend}: {_ncu_error(r)} (log: {raw / 'ncu_log.txt'})")
        imp = [ncu, "--import", rep, "--csv", "--print-units", "base"]
        r = _run(imp + ["--page", "raw"], log, 300)
        if r.returncode != 0 or '"ID"' not in r.stdout:  # an ncu without --print-units: units row scales
            imp = [ncu, "--import", rep, "--csv"]
            r = _run(imp + ["--page", "raw"], log, 300)
        if r.returncode != 0 or '"ID"' not in r.stdout:
            raise RtbenchError(f"ncu --import failed: {_ncu_error(r)}")
        (raw / "ncu_raw.csv").write_text(r.stdout, encoding="utf-8")
        r = _run(imp + ["--page", "raw", "--print-metric-instances", "details"], log, 300)
        if r.returncode == 0 and '"ID"' in r.stdout:
            (raw / "ncu_instances.csv").write_text(r.stdout, encoding="utf-8")
        r = _run(imp + ["--page", "source", "--print-source", "sass"], log, 300)
        if r.returncode == 0 and r.stdout.strip():
            (raw / "ncu_source.csv").write_text(r.stdout, encoding="utf-8")
        r = _run(imp + ["--page", "details"], log, 300)
        if r.returncode == 0 and r.stdout.strip():
            (raw / "ncu_details.csv").write_text(r.stdout, encoding="utf-8")
        if keep_report:
            shutil.copyfile(rep, raw / "profile.ncu-rep")
    meta = json.loads((raw / "target.json").read_text(encoding="utf-8")) if (raw / "target.json").exists() else {}
    meta["ncu"] = {"version": ncu_version(ncu), "set": section_set, "clock_control": clock_control,
                   "kernel_regex": kernel_regex, "launch_skip": launch_skip, "launch_count": launch_count,
                   "extra_metrics": len(extras), "command": " ".join(map(str, base[1:] + target[1:]))}
    (raw / "target.json").write_text(json.dumps(meta, indent=2, default=str), encoding="utf-8")
    return raw


# ---------------------------------------------------------------------------- the frames

def _profiler(on: bool) -> bool:
    """cudaProfilerStart/Stop; False when this backend has no CUDA (a CPU backend)."""
    try:
        import cupy
    except ImportError:
        return False
    try:
        cupy.cuda.runtime.deviceSynchronize()
    except Exception:  # no GPU: nothing to profile
        return False
    name = "Start" if on else "Stop"
    try:
        getattr(cupy.cuda.runtime, f"profiler{name}")()
        return True
    except Exception:
        pass
    try:  # the driver API's twin, which ncu watches as well
        import ctypes

        return ctypes.CDLL("libcuda.so.1")[f"cuProfiler{name}"]() == 0
    except Exception:
        return False


def render_frames(scene_name, backend_name, width, height, builder="binned", models=None,
                  warmup=2, frames=1, profile=True):
    """Renders warm-up then profiled frames; returns (info dict, heat array or None)."""
    import numpy as np

    from rtbench import tracers
    from rtbench.core.bvh import build
    from rtbench.core.camera import check_resolution, frame
    from rtbench.core.scenes import load_scene

    w, h = check_resolution(width, height)
    backend = tracers.get(backend_name)
    scene = load_scene(scene_name, models)
    bvh = None if backend.name == "embree" else build(scene, builder)
    prep = backend.prepare(scene, bvh=bvh)
    cam = frame(scene, w, h)
    warm_ms = []
    counted = None
    for _ in range(max(1, warmup)):  # the last warm-up frame counts nodes and triangles
        counted = backend.render(prep, cam, w, h)
        warm_ms.append(counted.timings.get("frame_ms"))
    # Profile the timed kernel alone: a backend that counts in a second launch (``count``) skips
    # it in the profiled frames; the counts of this same frame come from the warm-up above.
    had_count = getattr(backend, "count", None)
    if isinstance(had_count, bool):
        backend.count = False
    profiled = _profiler(True) if profile else False
    t0 = time.perf_counter()
    fr = None
    rays = 0
    for _ in range(frames):
        fr = backend.render(prep, cam, w, h)
        rays += fr.rays
    wall_ms = (time.perf_counter() - t0) * 1e3
    if profiled:
        _profiler(False)
    if isinstance(had_count, bool):
        backend.count = had_count
    counters = {k: int(v) * frames for k, v in counted.counters.items()}
    info = {
        "scene": scene.name, "triangles": int(scene.n_triangles), "backend": backend.name,
        "backend_kind": backend.kind, "width": w, "height": h, "builder": builder,
        "warmup_frames": warmup, "profiled_frames": frames, "rays": int(rays), "counters": counters,
        "warmup_frame_ms": warm_ms, "profiled_wall_ms": wall_ms, "profiler_range": profiled,
        "counting_launch_skipped": isinstance(had_count, bool),
        "bvh_stats": {k: (v if isinstance(v, (int, float, str)) else str(v))
                      for k, v in (prep.bvh_stats or {}).items()},
        "describe": backend.describe(),
    }
    if backend.kind == "gpu":
        try:
            from rtbench.tracers.cuda import device_info

            info["device"] = device_info()
        except Exception as e:  # the frames rendered, so the device facts are a nice-to-have
            info["device_error"] = str(e).splitlines()[0]
        if hasattr(backend, "kernel_attributes"):
            try:
                info["kernel_attributes"] = backend.kernel_attributes()
            except Exception as e:
                info["kernel_attributes_error"] = str(e).splitlines()[0]
    heat = None if counted.heat is None else np.asarray(counted.heat)
    backend.close()
    return info, heat


# ---------------------------------------------------------------------------- parsing

def _num(s):
    """A float from an ncu cell ('1,234.5', '12', 'n/a' -> nan); None for text."""
    s = (s or "").strip().strip('"')
    if s == "":
        return None
    if s.lower() in ("n/a", "nan", "-"):
        return NAN
    if _NUMBER.match(s):
        return float(s.replace(",", ""))
    lead = s.split(" (", 1)[0]  # an instance export's cell, '158 (0: 158)': its aggregate
    if lead != s and _NUMBER.match(lead):
        return float(lead.replace(",", ""))
    return None


def read_raw_csv(text: str, instances: str | None = None) -> list[dict]:
    """Kernels from ``ncu --csv --page raw``: one dict per profiled kernel with 'id', 'kernel',
    'block', 'grid', 'metrics' {name: float or str} and 'units' {name: unit}. Lines ncu or the
    application print before the table (==PROF==, warnings) are skipped. ``instances``, the same
    page exported with ``--print-metric-instances details``, adds the per-opcode histograms
    (``rec['instances'][name]`` = the raw cell), matched by launch ID; scalars stay from the
    plain export, which does not round them."""
    lines = text.splitlines()
    start = next((i for i, ln in enumerate(lines) if ln.startswith('"ID"')), None)
    if start is None:
        raise RtbenchError("not Nsight Compute raw CSV output (no \"ID\" header row)")
    rows = list(csv.reader(io.StringIO("\n".join(lines[start:]))))
    header = rows[0]
    units = {}
    out = []
    for row in rows[1:]:
        if not row or len(row) < len(header):
            continue
        cells = dict(zip(header, row))
        if cells["ID"] == "":  # the units row
            units = {k: v for k, v in cells.items() if k not in _ID_COLUMNS}
            continue
        if not cells["ID"].strip().isdigit():
            continue
        metrics, raw = {}, {}
        for k, v in cells.items():
            if k in _ID_COLUMNS:
                continue
            raw[k] = v
            n = _num(v)
            metrics[k] = v if n is None else n
        out.append({
            "id": int(cells["ID"]),
            "kernel": cells.get("Kernel Name") or cells.get("Function Name") or "?",
            "block": cells.get("Block Size", ""),
            "grid": cells.get("Grid Size", ""),
            "metrics": metrics,
            "units": units,
            "raw": raw,
            "instances": {k: v for k, v in raw.items() if "(" in v and ":" in v},
        })
    if not out:
        raise RtbenchError("Nsight Compute CSV holds no profiled kernel (did the frame launch any?)")
    if instances:
        try:
            inst = {r["id"]: r for r in read_raw_csv(instances)}
        except RtbenchError:
            inst = {}
        for r in out:
            other = inst.get(r["id"])
            if other is None or other["kernel"] != r["kernel"]:
                continue
            r["instances"] = {k: v for k, v in other["raw"].items() if "(" in v and ":" in v}
    return out


def parse_instances(value) -> dict[str, float]:
    """An instanced metric's cell ('(IMAD: 12; FFMA: 3)' or 'IMAD:12;FFMA:3') -> {instance: value}."""
    if not isinstance(value, str):
        return {}
    pairs = re.findall(r"([A-Za-z_][A-Za-z0-9_.]*)\s*[:=]\s*([+-]?[\d,]*\.?\d+(?:[eE][+-]?\d+)?)", value)
    return {k: float(v.replace(",", "")) for k, v in pairs}


_TIME_NS = {"nsecond": 1.0, "ns": 1.0, "usecond": 1e3, "us": 1e3, "msecond": 1e6, "ms": 1e6, "second": 1e9, "s": 1e9}
_PER_TIME = {"nsecond": 1e9, "usecond": 1e6, "msecond": 1e3, "second": 1.0, "ns": 1e9, "us": 1e6, "ms": 1e3, "s": 1.0}
_PREFIX = {"K": 1e3, "M": 1e6, "G": 1e9, "T": 1e12}


def unit_factor(unit: str) -> float:
    """The factor to ncu's base units (time in ns, bytes, Hz, plain counts) of a unit ncu printed
    with its 'auto' scaling ('usecond', 'Mbyte', 'Ghz', 'cycle/usecond', 'Kinst'); ncu's prefixes
    are decimal. 1 for base units and for anything unknown ('%', 'register/thread')."""
    u = (unit or "").strip()
    if u in _TIME_NS:
        return _TIME_NS[u]
    if "/" in u:  # a rate: scale the numerator's prefix, divide by the denominator's time
        num, den = u.split("/", 1)
        f = unit_factor(num) if num not in _TIME_NS else 1.0
        return f * _PER_TIME.get(den, 1.0)
    if u.lower() in ("hz", "khz", "mhz", "ghz"):
        return {"hz": 1.0, "khz": 1e3, "mhz": 1e6, "ghz": 1e9}[u.lower()]
    if len(u) > 1 and u[0] in _PREFIX and u[1:2].islower():
        return _PREFIX[u[0]]
    return 1.0


def metric(rec: dict, *names, default=NAN) -> float:
    """The first of ``names`` that ``rec`` holds as a number, in ncu's base units."""
    for n in names:
        v = rec["metrics"].get(n)
        if isinstance(v, float) and not math.isnan(v):
            return v * unit_factor(rec.get("units", {}).get(n, ""))
    return default


def short_name(kernel: str) -> str:
    """'render_thesis(const BVHNode *, ...)' -> 'render_thesis'; mangled names stay as they are."""
    k = kernel.strip()
    k = k.split("(", 1)[0].strip() if "(" in k else k
    return k.split()[-1] if k else "?"


# Launched inside a frame but not part of its work: cupy's own elementwise/reduction kernels
# (fills, sums) and the fast backend's launch gate (a spin that hides Python's launch gaps).
HELPER_KERNELS = re.compile(r"^(cupy_.*|gate)$")


def is_frame_kernel(kernel: str) -> bool:
    return not HELPER_KERNELS.match(short_name(kernel))


# ---------------------------------------------------------------------------- opcode mix

_OP_GROUPS = [  # (category, group, predicate on (opcode, modifiers))
    ("fp32 fma", "float", lambda o, m: o == "FFMA"),
    ("fp32 mul", "float", lambda o, m: o == "FMUL"),
    ("fp32 add", "float", lambda o, m: o == "FADD"),
    ("fp32 compare/min/max", "float", lambda o, m: o in ("FSETP", "FSET", "FMNMX", "FSEL", "FCHK")),
    ("fp32 special (rcp/sqrt)", "float", lambda o, m: o in ("MUFU", "FRND", "FSWZADD")),
    ("fp64", "float", lambda o, m: o.startswith("D") and o[1:] in ("ADD", "MUL", "FMA", "SETP", "MNMX")),
    ("fp16", "float", lambda o, m: o.startswith("H") and o[1:] in ("ADD2", "MUL2", "FMA2", "SETP2", "MNMX2")),
    ("int shift", "integer", lambda o, m: o in ("SHF", "SHL", "SHR") or (o == "IMAD" and "SHL" in m)),
    ("int shift+add (LEA)", "integer", lambda o, m: o == "LEA"),
    ("int move", "integer", lambda o, m: o in ("MOV", "MOV32I") or (o == "IMAD" and "MOV" in m)),
    ("int mul/mad", "integer", lambda o, m: o in ("IMAD", "IMUL", "XMAD", "IMADSP", "IDP")),
    ("int add", "integer", lambda o, m: o in ("IADD3", "IADD", "IADD32I", "IABS", "ISCADD")),
    ("int logic", "integer", lambda o, m: o in ("LOP3", "LOP", "LOP32I", "POPC", "FLO", "BREV", "BMSK", "PRMT")),
    ("int compare/select", "integer", lambda o, m: o in ("ISETP", "ICMP", "SEL", "IMNMX", "FSEL")),
    ("conversion", "integer", lambda o, m: o in ("I2F", "F2I", "F2F", "I2I", "I2FP", "F2IP", "FRND")),
    ("load global", "memory", lambda o, m: o in ("LDG", "LD")),
    ("load local (stack)", "memory", lambda o, m: o == "LDL"),
    ("load shared", "memory", lambda o, m: o == "LDS"),
    ("load texture", "memory", lambda o, m: o in ("TEX", "TLD", "TLD4", "TXD", "TXQ", "TMML", "SULD")),
    ("load constant", "memory", lambda o, m: o in ("LDC", "ULDC")),
    ("store", "memory", lambda o, m: o in ("STG", "STL", "STS", "ST", "RED", "ATOM", "ATOMG", "ATOMS", "SUST")),
    ("control", "control", lambda o, m: o in ("BRA", "BRX", "JMP", "JMX", "CALL", "RET", "EXIT", "BSSY",
                                               "BSYNC", "BREAK", "BMOV", "WARPSYNC", "YIELD", "NOP", "KILL",
                                               "BPT", "ACQBULK", "ELECT")),
    ("predicate/vote", "control", lambda o, m: o in ("PLOP3", "P2R", "R2P", "VOTE", "VOTEU", "PSETP")),
]


def classify_opcode(text: str) -> tuple[str, str]:
    """A SASS instruction or opcode ('IMAD.SHL.U32 R2, R0, 0x4, RZ', '@P0 BRA', 'FFMA') ->
    (category, group). Uniform-datapath ops (UIADD3, ...) count as their vector twin."""
    t = text.strip()
    t = re.sub(r"^@!?U?P[T0-9]+\s+", "", t)  # predicate guard
    word = t.split()[0] if t else ""
    parts = word.split(".")
    op, mods = parts[0].upper(), [p.upper() for p in parts[1:]]
    if op.startswith("U") and op not in ("UNKNOWN",) and len(op) > 2:
        twin = op[1:]
        if any(pred(twin, mods) for _, _, pred in _OP_GROUPS):
            op = twin
    for cat, group, pred in _OP_GROUPS:
        if pred(op, mods):
            return cat, group
    return "other", "other"


def read_source_csv(text: str) -> dict[str, dict[str, float]]:
    """``ncu --page source --csv --print-source sass`` -> {kernel: {category: thread instructions}}
    (warp instructions where the thread count is missing). One table per kernel; a kernel's name
    line ('Kernel Name: x' or a lone quoted name) may precede its table."""
    out: dict[str, dict[str, float]] = {}
    kernel = "?"
    header = None
    src_col = cnt_col = None
    for row in csv.reader(io.StringIO(text)):
        if not row or not any(c.strip() for c in row):
            continue
        first = row[0].strip()
        if len(row) <= 2 and not _num(first):
            name = first.split(":", 1)[1].strip() if first.lower().startswith(("kernel", "function")) and ":" in first else first
            if name and not name.startswith("=="):
                kernel = name
            header = None
            continue
        if any(c.strip() == "Source" for c in row):
            header = [c.strip() for c in row]
            src_col = header.index("Source")
            cnt_col = next((header.index(c) for c in ("Thread Instructions Executed", "Predicated-On Thread Instructions Executed",
                                                       "Instructions Executed", "inst_executed") if c in header), None)
            continue
        if header is None or cnt_col is None or len(row) <= max(src_col, cnt_col):
            continue
        n = _num(row[cnt_col])
        if not n:
            continue
        cat, _ = classify_opcode(row[src_col])
        d = out.setdefault(kernel, {})
        d[cat] = d.get(cat, 0.0) + n
    return out


# ---------------------------------------------------------------------------- tidy tables

def _div(a, b) -> float:
    """a / b, nan when b is 0 or missing."""
    try:
        return a / b if b and not math.isnan(b) else NAN
    except TypeError:
        return NAN


def _group_of(cat: str) -> str:
    for c, g, _ in _OP_GROUPS:
        if c == cat:
            return g
    return "other"


def kernel_row(rec: dict, meta: dict) -> dict:
    dev = meta.get("device") or {}
    ms = metric(rec, "gpu__time_duration.sum") / 1e6  # base unit ns
    fl = {p: metric(rec, f"smsp__sass_thread_inst_executed_op_{c}add_pred_on.sum", default=0.0)
          + metric(rec, f"smsp__sass_thread_inst_executed_op_{c}mul_pred_on.sum", default=0.0)
          + 2 * metric(rec, f"smsp__sass_thread_inst_executed_op_{c}fma_pred_on.sum", default=0.0)
          for c, p in PRECISION.items()}
    clock_hz = metric(rec, "sm__cycles_elapsed.avg.per_second")
    peak = dev.get("fp32_peak_gflops", NAN)
    peak_here = NAN
    if dev.get("sms") and dev.get("clock_mhz") and not math.isnan(clock_hz):
        lanes = peak / (2 * dev["sms"] * dev["clock_mhz"] * 1e-3)
        peak_here = 2 * lanes * dev["sms"] * clock_hz / 1e9
    gflops = _div(fl["fp32"], ms * 1e6)  # FLOP / ns = GFLOP/s
    return {
        "kernel": short_name(rec["kernel"]),
        "id": rec["id"],
        "frame_kernel": is_frame_kernel(rec["kernel"]),
        "block": rec["block"],
        "grid": rec["grid"],
        "duration_ms": ms,
        "registers_per_thread": metric(rec, "launch__registers_per_thread"),
        "achieved_occupancy_pct": metric(rec, "sm__warps_active.avg.pct_of_peak_sustained_active"),
        "theoretical_occupancy_pct": metric(rec, "sm__maximum_warps_per_active_cycle_pct"),
        "sm_clock_mhz": clock_hz / 1e6,
        "ipc": metric(rec, "sm__inst_executed.avg.per_cycle_active"),
        "sm_throughput_pct": metric(rec, "sm__throughput.avg.pct_of_peak_sustained_elapsed"),
        "memory_throughput_pct": metric(rec, "gpu__compute_memory_throughput.avg.pct_of_peak_sustained_elapsed"),
        "dram_throughput_pct": metric(rec, "dram__throughput.avg.pct_of_peak_sustained_elapsed"),
        "l1_hit_pct": metric(rec, "l1tex__t_sector_hit_rate.pct"),
        "l2_hit_pct": metric(rec, "lts__t_sector_hit_rate.pct"),
        "fp32_flop": fl["fp32"],
        "fp64_flop": fl["fp64"],
        "fp16_flop": fl["fp16"],
        "fp32_gflops": gflops,
        "fp32_peak_gflops": peak,
        "fp32_peak_gflops_at_clock": peak_here,
        "fp32_pct_of_peak": 100 * _div(gflops, peak),
        "inst_executed": metric(rec, "smsp__inst_executed.sum"),
        "thread_inst_executed": metric(rec, "smsp__thread_inst_executed.sum"),
        "dram_read_bytes": metric(rec, "dram__bytes_read.sum"),
        "l2_read_bytes": 32 * metric(rec, "lts__t_sectors_srcunit_tex_op_read.sum"),
        "l2_bytes": metric(rec, "lts__t_bytes.sum"),
        "l1_bytes": metric(rec, "l1tex__t_bytes.sum"),
        "l1_global_load_bytes": 32 * metric(rec, "l1tex__t_sectors_pipe_lsu_mem_global_op_ld.sum"),
        "l1_local_load_bytes": 32 * metric(rec, "l1tex__t_sectors_pipe_lsu_mem_local_op_ld.sum"),
        "l1_texture_bytes": 32 * metric(rec, "l1tex__t_sectors_pipe_tex_mem_texture.sum"),
        "global_sectors_per_request": _div(metric(rec, "l1tex__t_sectors_pipe_lsu_mem_global_op_ld.sum"),
                                           metric(rec, "l1tex__t_requests_pipe_lsu_mem_global_op_ld.sum")),
    }


def flop_rows(rec: dict) -> list[dict]:
    rows = []
    for c, p in PRECISION.items():
        for kind in ("add", "mul", "fma"):
            n = metric(rec, f"smsp__sass_thread_inst_executed_op_{c}{kind}_pred_on.sum", default=NAN)
            if math.isnan(n):
                continue
            rows.append({"kernel": short_name(rec["kernel"]), "precision": p, "kind": kind,
                         "instructions": n, "flop": n * (2 if kind == "fma" else 1)})
    tot = sum(r["flop"] for r in rows)
    for r in rows:
        r["share"] = r["flop"] / tot if tot else 0.0
    return rows


def stall_rows(rec: dict) -> list[dict]:
    """Warp stall reasons of one kernel from the best metric family present, as shares of all
    stalled samples ('selected', a warp issuing, is kept but is no stall and has no share)."""
    for family, rx in _STALL_FAMILIES:
        vals = {}
        for name, v in rec["metrics"].items():
            m = rx.match(name)
            if not m or not isinstance(v, float) or math.isnan(v):
                continue
            reason = m.group(1)
            if reason.endswith("_not_issued") or reason in ("sample_count",):
                continue
            vals[reason] = vals.get(reason, 0.0) + v
        if sum(vals.values()) > 0:
            stalled = sum(v for r, v in vals.items() if r != "selected")
            return [{"kernel": short_name(rec["kernel"]), "reason": r, "thesis_name": THESIS_STALL.get(r, "other"),
                     "value": v, "share": (v / stalled if stalled and r != "selected" else NAN), "family": family}
                    for r, v in sorted(vals.items(), key=lambda kv: -kv[1])]
    return []


def instruction_rows(rec: dict, source: dict | None) -> list[dict]:
    """The instruction mix of one kernel: from the SASS source page when there is one, else from
    the per-opcode instanced metric, else from ncu's coarse instruction classes."""
    name = short_name(rec["kernel"])
    counts, how = {}, None
    if source:
        for k, d in source.items():
            if short_name(k) == name or k == rec["kernel"]:
                counts, how = dict(d), "sass source (thread instructions)"
                break
    if not counts:
        for mname in ("sass__inst_executed_per_opcode_with_modifier_all", "sass__thread_inst_executed_per_opcode",
                      "sass__inst_executed_per_opcode"):
            inst = parse_instances(rec.get("instances", {}).get(mname) or rec["metrics"].get(mname))
            if inst:
                for op, n in inst.items():
                    cat, _ = classify_opcode(op)
                    counts[cat] = counts.get(cat, 0.0) + n
                how = mname
                break
    if not counts:
        for c in ("fp32", "fp64", "fp16", "integer", "bit", "conversion", "control", "memory", "misc",
                  "inter_thread_communication", "uniform"):
            n = metric(rec, f"smsp__sass_thread_inst_executed_op_{c}_pred_on.sum")
            if not math.isnan(n):
                counts[c] = n
        how = "ncu instruction classes"
    tot = sum(counts.values())
    return [{"kernel": name, "category": c, "group": _group_of(c), "count": n, "share": n / tot if tot else 0.0,
             "source": how} for c, n in sorted(counts.items(), key=lambda kv: -kv[1])]


def bytes_rows(krows: list[dict], meta: dict) -> list[dict]:
    """Bytes fetched per ray at each level, per frame kernel and, with several, over the frame
    ('(frame)'); and per BVH fetch (a node visited or a triangle tested), the measure of chapter
    6's padded-float4 complaint."""
    frame = [r for r in krows if r["frame_kernel"]] or krows
    rays = meta.get("rays") or 0
    c = meta.get("counters") or {}
    fetches = (c.get("nodes_visited") or 0) + (c.get("tris_tested") or 0)
    levels = [("DRAM read", "dram_read_bytes"), ("L2 read (from L1)", "l2_read_bytes"),
              ("L1 global loads", "l1_global_load_bytes"), ("L1 texture", "l1_texture_bytes"),
              ("L1 local loads (stack)", "l1_local_load_bytes"), ("L1 all", "l1_bytes")]
    groups = [(r["kernel"], [r]) for r in frame] + ([("(frame)", frame)] if len(frame) > 1 else [])
    out = []
    for kernel, rows in groups:
        for level, key in levels:
            vals = [r[key] for r in rows if not math.isnan(r[key])]
            if not vals:
                continue
            b = sum(vals)
            out.append({"kernel": kernel, "level": level, "bytes": b, "rays": rays,
                        "bytes_per_ray": _div(b, rays), "bvh_fetches": fetches, "bytes_per_fetch": _div(b, fetches)})
    return out


def read_raw_file(raw_dir, name: str) -> str | None:
    """A raw ncu file's text, from NAME or its gzipped NAME.gz (committed runs keep the big
    ones compressed); None when neither is there."""
    import gzip

    p = Path(raw_dir) / name
    if p.exists():
        return p.read_text(encoding="utf-8")
    if p.with_name(name + ".gz").exists():
        return gzip.decompress(p.with_name(name + ".gz").read_bytes()).decode("utf-8")
    return None


def load_raw(raw_dir) -> tuple[list[dict], dict, dict | None]:
    raw = Path(raw_dir)
    recs = read_raw_csv(read_raw_file(raw, "ncu_raw.csv"), read_raw_file(raw, "ncu_instances.csv"))
    meta = json.loads(read_raw_file(raw, "target.json") or "{}")
    src_text = read_raw_file(raw, "ncu_source.csv")
    return recs, meta, (read_source_csv(src_text) if src_text is not None else None)


def build_tables(profile_dir) -> dict:
    """Tidy DataFrames from every ``raw/<backend>/`` holding an ncu CSV:
    {'kernels', 'flops', 'stalls', 'instructions', 'bytes_per_ray'}."""
    import pandas as pd

    tables = {k: [] for k in ("kernels", "flops", "stalls", "instructions", "bytes_per_ray")}
    for raw in sorted(Path(profile_dir, "raw").glob("*/ncu_raw.csv")):
        backend = raw.parent.name
        recs, meta, src = load_raw(raw.parent)
        krows = [kernel_row(r, meta) for r in recs]
        for r in krows:
            r["rays"] = meta.get("rays", NAN)
        tagged = {
            "kernels": krows,
            "flops": [r for rec in recs for r in flop_rows(rec)],
            "stalls": [r for rec in recs for r in stall_rows(rec)],
            "instructions": [r for rec in recs for r in instruction_rows(rec, src)],
            "bytes_per_ray": bytes_rows(krows, meta),
        }
        for k, rows in tagged.items():
            tables[k] += [{"backend": backend, "scene": meta.get("scene"), "width": meta.get("width"),
                           "height": meta.get("height"), **r} for r in rows]
    return {k: pd.DataFrame(v) for k, v in tables.items()}


def frame_totals(tables: dict) -> dict:
    """Per backend, sums over the frame kernels (cupy helpers left out): FLOPs, time, GFLOP/s,
    stall shares, instruction shares. What the plots and summary show."""
    out = {}
    k = tables["kernels"]
    if k.empty:
        return out
    for backend, kb in k.groupby("backend", sort=False):
        fk = kb[kb["frame_kernel"]] if kb["frame_kernel"].any() else kb
        names = set(fk["kernel"])
        ms = fk["duration_ms"].sum()
        w = fk["duration_ms"] / ms if ms > 0 else None

        def wavg(col):
            if w is None or fk[col].isna().all():
                return NAN
            return float((fk[col].fillna(0) * w).sum())

        t = {"kernels": sorted(names), "duration_ms": float(ms), "rays": float(fk["rays"].iloc[0]),
             "fp32_flop": float(fk["fp32_flop"].sum()), "fp64_flop": float(fk["fp64_flop"].sum()),
             "fp32_peak_gflops": float(fk["fp32_peak_gflops"].iloc[0]),
             "registers_per_thread": float(fk["registers_per_thread"].max())}
        t["fp32_gflops"] = t["fp32_flop"] / (ms * 1e6) if ms > 0 else NAN
        t["fp32_pct_of_peak"] = 100 * t["fp32_gflops"] / t["fp32_peak_gflops"] if t["fp32_peak_gflops"] else NAN
        for col in ("achieved_occupancy_pct", "theoretical_occupancy_pct", "memory_throughput_pct",
                    "dram_throughput_pct", "sm_throughput_pct", "l1_hit_pct", "l2_hit_pct", "ipc",
                    "global_sectors_per_request"):
            t[col] = wavg(col)
        for name in ("flops", "stalls", "instructions"):
            d = tables[name]
            d = d[(d["backend"] == backend) & d["kernel"].isin(names)] if not d.empty else d
            key, val = {"flops": (["precision", "kind"], "flop"), "stalls": (["reason", "thesis_name"], "value"),
                        "instructions": (["category", "group"], "count")}[name]
            if d.empty:
                t[name] = []
                continue
            g = d.groupby(key, sort=False)[val].sum().reset_index()
            base = g[g["reason"] != "selected"][val].sum() if name == "stalls" else g[val].sum()
            g["share"] = g[val] / base if base else 0.0
            if name == "stalls":
                g.loc[g["reason"] == "selected", "share"] = NAN
            t[name] = g.sort_values(val, ascending=False).to_dict("records")
        b = tables["bytes_per_ray"]
        if not b.empty:
            b = b[b["backend"] == backend]
            b = b[b["kernel"] == "(frame)"] if (b["kernel"] == "(frame)").any() else b
        t["bytes_per_ray"] = b.to_dict("records") if not b.empty else []
        out[backend] = t
    return out


def write_tables(profile_dir) -> dict:
    """Builds the tidy tables from raw/ and writes them as CSV (atomically); returns them."""
    tables = build_tables(profile_dir)
    for name, df in tables.items():
        path = Path(profile_dir) / f"{name}.csv"
        if df.empty:
            path.unlink(missing_ok=True)
            continue
        tmp = path.with_suffix(".csv.tmp")
        df.to_csv(tmp, index=False)
        os.replace(tmp, path)
    return tables


# ---------------------------------------------------------------------------- the summary

THESIS_FINDINGS = (
    "The thesis (section 5.3, GTX 1060, Nsight): the kernel used only single-precision operations "
    "and reached far below the 4,375 GFLOP/s peak (Figure 5.5); warps stalled most on memory "
    "dependency and second most on execution dependency (Figure 5.6); floating-point instructions "
    "were a small share while integer shifts and integer adds were large, attributed to the "
    "compiler (Figure 5.7); and float3 data padded to float4 was read anyway (chapter 6)."
)


# What each backend's layout reads per step and how much of it is padding (from the structs in
# rtbench.core.bvh.layout and the kernels' loads; no measurement): the yardstick for bytes per fetch.
LAYOUT_NOTES = {
    "cuda-thesis": "the thesis's layout reads an int4 node info (16 B, 12 used) per node visited, two "
                   "48-B float4-padded child boxes (36 B used each) per inner node, and per triangle "
                   "a 4-B index, an int4 face (12 B used) and three float4 vertices (36 B used): a quarter "
                   "of every 16-B load is padding",
    "cuda": "the fast layout reads one 64-B node holding both children's boxes and links (all used) per "
            "inner node and a 48-B triangle of three float4 (v0, e1, e2; v0.w holds the id, 40 B used)",
}


def _pct(x) -> str:
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{100 * x:.1f}%"


def _fmt(x, spec=".1f") -> str:
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


def _share(rows, pred) -> float:
    return sum(r["share"] for r in rows if pred(r) and not math.isnan(r["share"]))


def summary_markdown(totals: dict, heat: dict | None = None, meta: dict | None = None) -> str:
    """The profile in words, every figure from the tables: ours beside the thesis's findings."""
    heat = heat or {}
    meta = meta or {}
    out = ["# Profile: what the GPU spends its frame on (cf. thesis section 5.3)", "", THESIS_FINDINGS, ""]
    for backend, t in totals.items():
        m = meta.get(backend, {})
        dev = (m.get("device") or {}).get("gpu", "?")
        out += [f"## {backend}", "",
                f"{m.get('scene', '?')} at {m.get('width', '?')}x{m.get('height', '?')} on {dev}; "
                f"kernel(s) {', '.join(t['kernels'])}: {_fmt(t['duration_ms'], '.3f')} ms under ncu, "
                f"{int(t['rays']) if not math.isnan(t['rays']) else '?'} rays (primary + shadow); "
                f"ncu {((m.get('ncu') or {}).get('version') or '?')}.", ""]
        # Figure 5.5
        fp64 = t["fp64_flop"]
        out.append(f"- **FLOPs (Fig. 5.5).** {t['fp32_flop']:.3g} FP32 FLOP and {fp64:.3g} FP64 FLOP per frame"
                   + (" (single precision only, as in the thesis)" if fp64 == 0 else " (the thesis had none in FP64)")
                   + f"; {_fmt(t['fp32_gflops'], '.0f')} GFLOP/s = {_fmt(t['fp32_pct_of_peak'], '.2f')}% of the "
                   f"{_fmt(t['fp32_peak_gflops'], '.0f')} GFLOP/s FP32 peak.")
        kinds = ", ".join(f"{r['precision']} {r['kind']} {_pct(r['share'])}" for r in t["flops"] if r["flop"] > 0)
        if kinds:
            out.append(f"  FLOPs by kind: {kinds}.")
        # Figure 5.6
        st = [r for r in t["stalls"] if r["reason"] != "selected"]
        if st:
            first, second = st[0], st[1] if len(st) > 1 else None
            mem = _share(st, lambda r: r["thesis_name"] == "memory dependency")
            exe = _share(st, lambda r: r["thesis_name"] == "execution dependency")
            order = sorted({r["thesis_name"] for r in st},
                           key=lambda n: -_share(st, lambda r, n=n: r["thesis_name"] == n))
            agree = order[:2] == ["memory dependency", "execution dependency"]
            out.append(f"- **Stalls (Fig. 5.6).** Top reasons: {first['reason']} ({first['thesis_name']}) "
                       f"{_pct(first['share'])}" + (f", then {second['reason']} ({second['thesis_name']}) "
                                                    f"{_pct(second['share'])}" if second else "")
                       + f". In the thesis's terms: memory dependency {_pct(mem)}, execution dependency "
                       f"{_pct(exe)} (wait + short scoreboard); ranking {' > '.join(order[:3])} — "
                       + ("the thesis's order holds." if agree else "this differs from the thesis's order "
                          "(memory dependency, then execution dependency)."))
        ins = t["instructions"]
        if ins:
            fp = _share(ins, lambda r: r["group"] == "float")
            sh = _share(ins, lambda r: r["category"] in ("int shift", "int shift+add (LEA)"))
            ia = _share(ins, lambda r: r["category"] == "int add")
            im = _share(ins, lambda r: r["category"] == "int mul/mad")
            integer = _share(ins, lambda r: r["group"] == "integer")
            arith = _div(fp, fp + integer)
            top3 = ", ".join(f"{r['category']} {_pct(r['share'])}" for r in ins[:3])
            out.append(f"- **Instruction mix (Fig. 5.7).** Floating point {_pct(fp)} of executed instructions, "
                       f"integer {_pct(integer)} (shifts incl. LEA {_pct(sh)}, adds {_pct(ia)}, mul/mad "
                       f"{_pct(im)}); of the arithmetic (float + integer) FP is {_pct(arith)}; largest: {top3}. "
                       + ("As in the thesis, FP is the smaller part." if fp < integer else
                          "Unlike the thesis, FP outweighs integer work."))
        by = {r["level"]: r for r in t["bytes_per_ray"]}
        if by:
            parts = [f"{lv} {_fmt(r['bytes_per_ray'], '.0f')} B" for lv, r in by.items() if lv != "L1 all"]
            fetch = next((r for lv, r in by.items() if lv in ("L1 global loads", "L1 texture") and r["bytes"] > 0), None)
            spr = t.get("global_sectors_per_request", NAN)
            out.append("- **Bytes per ray (chapter 6).** " + ", ".join(parts) + "."
                       + (f" Per BVH fetch (node visited or triangle tested) {_fmt(fetch['bytes_per_fetch'], '.1f')} B "
                          f"at {fetch['level']}." if fetch and not math.isnan(fetch["bytes_per_fetch"]) else "")
                       + (f" {_fmt(spr, '.1f')} 32-B sectors per warp-wide global load request." if not math.isnan(spr) else "")
                       + (f" Layout: {LAYOUT_NOTES[backend]}." if backend in LAYOUT_NOTES else ""))
        out.append(f"- **Occupancy and memory.** achieved occupancy {_fmt(t['achieved_occupancy_pct'])}% "
                   f"(theoretical {_fmt(t['theoretical_occupancy_pct'])}%), {_fmt(t['registers_per_thread'], '.0f')} "
                   f"registers per thread, memory throughput {_fmt(t['memory_throughput_pct'])}% of peak "
                   f"(DRAM {_fmt(t['dram_throughput_pct'])}%), L1 hit {_fmt(t['l1_hit_pct'])}%, "
                   f"L2 hit {_fmt(t['l2_hit_pct'])}%, IPC {_fmt(t['ipc'], '.2f')}.")
        out.append("")
    if heat:
        out += ["## BVH cost heat maps", ""]
        for backend, h in heat.items():
            out.append(f"- {backend}: mean {h['mean']:.1f}, p99 {h['p99']:.0f}, max {h['max']:.0f} nodes + "
                       f"triangles per pixel ({h['file']}).")
        out.append("")
    return "\n".join(out)


def heat_stats(heat) -> dict:
    import numpy as np

    h = np.asarray(heat, dtype=np.float64)
    return {"mean": float(h.mean()), "p99": float(np.percentile(h, 99)), "max": float(h.max())}
