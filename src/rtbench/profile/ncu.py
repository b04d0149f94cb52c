"""Running Nsight Compute: find ncu, check a backend can be profiled, run it on the frames of
rtbench.profile.target and store its CSV exports in raw/<backend>/."""

from __future__ import annotations

import functools
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

from ..core.errors import RtbenchError

# The profiled program: a module of the installed package (no checkout needed), and how its
# errors reach us through ncu's stderr.
TARGET_MODULE = "rtbench.profile.target"
ERROR_PREFIX = "profile_target: error: "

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
    # warp execution efficiency: threads active per warp instruction (of 32)
    "smsp__thread_inst_executed_per_inst_executed.ratio",
    "smsp__thread_inst_executed_pred_on_per_inst_executed.ratio",
    # the roofline: bytes moved at DRAM and L2, and the peaks of the same run (per cycle x clock)
    "dram__bytes.sum",
    "dram__bytes.sum.peak_sustained",
    "dram__cycles_elapsed.avg.per_second",
    "lts__t_bytes.sum.peak_sustained",
    "lts__cycles_elapsed.avg.per_second",
    "sm__sass_thread_inst_executed_op_ffma_pred_on.sum.peak_sustained",
] + [f"smsp__sass_thread_inst_executed_op_{p}{k}_pred_on.sum" for p in "fdh" for k in ("add", "mul", "fma")] + [
    f"smsp__sass_thread_inst_executed_op_{c}_pred_on.sum"
    for c in ("fp32", "fp64", "fp16", "integer", "bit", "conversion", "control", "memory", "misc",
              "inter_thread_communication", "uniform")
]

# Instruction-level (SASS-patching) metrics: not listed by --query-metrics, so asked for in a first
# attempt only; opcodes with modifiers tell IMAD.SHL (a shift) from IMAD (a multiply-add).
SASS_METRICS = ["sass__inst_executed_per_opcode", "sass__inst_executed_per_opcode_with_modifier_all"]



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
    if tracers.backend_class(backend_name).kind != "gpu":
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
                    keep_report=False, effects=None, from_start=None, label=None, metrics=None) -> Path:
    """Runs ncu on the frames of ``python -m rtbench.profile.target`` and stores raw/<backend>/; returns it.
    The binary report (for the Nsight Compute GUI) is kept as raw/<backend>/profile.ncu-rep only
    with ``keep_report``: it is large, and every table comes from the CSV exports.

    ``effects``: an effects frame instead of today's, as a dict of rtbench.core.effects.settings'
    arguments ({'effects': 'ao', 'spp': 16, 'depth': 0, 'material': None}); the backend renders
    it as ``render_effects`` does (cuda: its megakernel). ``from_start``: watch the whole run
    (True) or only the profiled frames' range (False) whatever launch_skip/launch_count say;
    None: the whole run exactly when either is given. ``label``: a name for the frame in the
    tables (target.json 'frame'; default the folder's name). ``metrics``: collect only these
    metrics (names ncu does not list are dropped; device attributes are tried first, then
    dropped) instead of EXTRA_METRICS, and only the raw page is exported: a frame in seconds
    (pass ``section_set=None`` for no section set at all)."""
    import tempfile

    with tempfile.TemporaryDirectory(prefix="rtbench-ncu-") as tmp:
        return _profile_backend(backend, scene, width, height, raw_dir, Path(tmp) / "profile.ncu-rep",
                                builder=builder, models=models, warmup=warmup, frames=frames,
                                kernel_regex=kernel_regex, clock_control=clock_control,
                                section_set=section_set, launch_skip=launch_skip, launch_count=launch_count,
                                timeout=timeout, keep_report=keep_report, effects=effects, from_start=from_start,
                                label=label, metrics=metrics)


def target_effects_args(effects) -> list:
    """The target's command-line arguments of an effects frame (profile_backend's ``effects``)."""
    if not effects:
        return []
    unknown = set(effects) - {"effects", "spp", "depth", "material"}
    if unknown or not effects.get("effects"):
        raise RtbenchError(f"bad effects frame {effects!r}: give 'effects' and optionally spp, depth, material")
    out = ["--effects", effects["effects"]]
    for k in ("spp", "depth", "material"):
        if effects.get(k) is not None:
            out += [f"--{k}", effects[k]]
    return out


def _profile_backend(backend, scene, width, height, raw_dir, rep, *, builder, models, warmup, frames,
                     kernel_regex, clock_control, section_set, launch_skip, launch_count, timeout, keep_report,
                     effects=None, from_start=None, label=None, metrics=None):
    ncu = find_ncu()
    check_profilable(backend)
    raw = Path(raw_dir)
    raw.mkdir(parents=True, exist_ok=True)
    for stale in ("ncu_raw.csv", "ncu_instances.csv", "ncu_source.csv", "ncu_details.csv", "target.json", "heat.npz",
                  "profile.ncu-rep", "ncu_instances.csv.gz", "ncu_source.csv.gz", "ncu_log.txt.gz"):
        (raw / stale).unlink(missing_ok=True)
    target = [sys.executable, "-m", TARGET_MODULE, "--scene", scene, "--backend", backend, "--width", width,
              "--height", height, "--builder", builder, "--warmup", warmup, "--frames", frames,
              "--meta", raw / "target.json", "--heat", raw / "heat.npz"]
    if models:
        target += ["--models", models]
    target += target_effects_args(effects)
    if label:
        target += ["--label", label]
    with open(raw / "ncu_log.txt", "w", encoding="utf-8") as log:
        if metrics is None:
            extras = usable_metrics(EXTRA_METRICS, query_metrics(ncu))
            attempts = (extras + SASS_METRICS, extras, [])
        else:  # device attributes may be missing from --query-metrics: tried, then left out
            known = query_metrics(ncu)
            extras = [m for m in metrics if m.startswith("device__") or m in usable_metrics([m], known)]
            attempts = (extras, [m for m in extras if not m.startswith("device__")])
        # Default: every kernel between cudaProfilerStart/Stop. With launch_skip/launch_count the
        # whole run is watched and ncu counts launches itself (for a target that can't mark a range).
        by_count = launch_skip is not None or launch_count is not None
        if from_start is not None:
            by_count = bool(from_start)
        base = [ncu] + (["--set", section_set] if section_set else []) + [
                "--profile-from-start", "on" if by_count else "off",
                "--target-processes", "all", "--clock-control", clock_control,
                "--export", rep.with_suffix(""), "--force-overwrite"]
        if kernel_regex:
            base += ["--kernel-name", f"regex:{kernel_regex}"]
        if launch_skip is not None:
            base += ["--launch-skip", launch_skip]
        if launch_count is not None:
            base += ["--launch-count", launch_count]
        # One unknown metric fails the whole run: fall back to fewer extras, then the set alone.
        for attempt in attempts:
            r = _run(base + (["--metrics", ",".join(attempt)] if attempt else []) + target, log, timeout)
            # ncu may name an unknown metric and still exit 0, without a report: try again then.
            if (r.returncode == 0 and rep.exists()) or ERROR_PREFIX in r.stderr:
                break
            if "No kernels were profiled" in r.stdout + r.stderr and "ERR" not in r.stdout + r.stderr:
                break
        if ERROR_PREFIX in r.stderr:
            raise RtbenchError(r.stderr.split(ERROR_PREFIX, 1)[1].splitlines()[0])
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
        if metrics is None:  # a metrics-only run has no instances, source or sections to export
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


