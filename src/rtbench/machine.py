"""The machine's state, so that a slow cell can be told from a throttled one.

``static()``: once per run (metadata.json's machine.host): CPU model, the instruction-set flags
that matter to a tracer's kernels (SIMD families), logical and physical cores, RAM.
``snapshot()``: at each cell's start and end (cells/KEY.json's "state", never in samples.csv):
the CPU cores' frequency and governor (/sys cpufreq, else /proc/cpuinfo's "cpu MHz"), the load,
and the GPU's SM and memory clocks, power draw and limit, temperature and throttle reasons through
NVML (nvidia-ml-py, in the GPU extras). A missing part is recorded as unavailable with its reason,
never guessed.

``throttled(state)`` names the slowdown reasons of a cell's snapshots (power cap, thermal,
hardware slowdown, power brake); idle, application clocks and sync boost are not slowdowns.
"""

from __future__ import annotations

import os
import platform
import re
import time
from pathlib import Path

SYS_CPU = Path("/sys/devices/system/cpu")
PROC_CPUINFO = Path("/proc/cpuinfo")
PROC_MEMINFO = Path("/proc/meminfo")

# NVML's clocks-event (throttle) reason bits (nvml.h, nvmlClocksEventReason*)
THROTTLE_BITS = {
    0x1: "gpu_idle", 0x2: "applications_clocks_setting", 0x4: "sw_power_cap", 0x8: "hw_slowdown",
    0x10: "sync_boost", 0x20: "sw_thermal_slowdown", 0x40: "hw_thermal_slowdown",
    0x80: "hw_power_brake_slowdown", 0x100: "display_clock_setting",
}
SLOWDOWNS = {"sw_power_cap", "hw_slowdown", "sw_thermal_slowdown", "hw_thermal_slowdown", "hw_power_brake_slowdown"}
# SIMD and bit-manipulation families a tracer's compiled kernels may use (x86 and Arm names)
ISA_FLAG = re.compile(r"^(sse\d?(_\d)?|ssse3|avx\w*|fma\w*|f16c|bmi\d|popcnt|amx\w*|asimd\w*|sve\w*|neon)$")


def _read(p: Path) -> str | None:
    try:
        return p.read_text(encoding="utf-8", errors="replace")
    except OSError:
        return None


# ---------------------------------------------------------------- once per run

def _cpuinfo() -> list[dict]:
    text = _read(PROC_CPUINFO) or ""
    out, cur = [], {}
    for line in text.splitlines():
        if not line.strip():
            if cur:
                out.append(cur)
            cur = {}
            continue
        k, _, v = line.partition(":")
        cur[k.strip()] = v.strip()
    if cur:
        out.append(cur)
    return out


def static() -> dict:
    """CPU model, ISA flags, cores, RAM (each None where this system does not say)."""
    info = _cpuinfo()
    first = info[0] if info else {}
    flags = (first.get("flags") or first.get("Features") or "").split()
    phys = {(c.get("physical id"), c.get("core id")) for c in info if "core id" in c}
    ram = None
    for line in (_read(PROC_MEMINFO) or "").splitlines():
        if line.startswith("MemTotal:"):
            ram = int(line.split()[1]) * 1024
    return {
        "cpu_model": first.get("model name") or platform.processor() or platform.machine() or None,
        "arch": platform.machine(),
        "isa_flags": sorted(f for f in flags if ISA_FLAG.match(f)),
        "cores_logical": os.cpu_count(),
        "cores_physical": len(phys) or None,
        "sockets": len({c.get("physical id") for c in info if "physical id" in c}) or None,
        "ram_bytes": ram,
        "source": str(PROC_CPUINFO) if info else "platform (no /proc/cpuinfo)",
    }


# ---------------------------------------------------------------- per cell

def cpu_state() -> dict:
    """Mean, min and max of the cores' current frequency (MHz), the governors, the 1-minute load."""
    mhz, govs, source = [], set(), None
    for d in sorted(SYS_CPU.glob("cpu[0-9]*/cpufreq")):
        v = _read(d / "scaling_cur_freq")
        if v and v.strip().isdigit():
            mhz.append(int(v) / 1e3)
            source = "sysfs cpufreq"
        g = _read(d / "scaling_governor")
        if g:
            govs.add(g.strip())
    if not mhz:
        mhz = [float(c["cpu MHz"]) for c in _cpuinfo() if c.get("cpu MHz")]
        source = "/proc/cpuinfo" if mhz else None
    try:
        load = round(os.getloadavg()[0], 2)
    except OSError:
        load = None
    if not mhz:
        return {"unavailable": "no cpufreq in /sys and no 'cpu MHz' in /proc/cpuinfo", "load1": load}
    return {"mhz_mean": round(sum(mhz) / len(mhz), 1), "mhz_min": round(min(mhz), 1), "mhz_max": round(max(mhz), 1),
            "governor": ",".join(sorted(govs)) or None, "source": source, "load1": load}


class _Nvml:
    """NVML, initialised once per process; ``why`` says why not where it cannot be."""

    def __init__(self):
        self.nv = self.handle = self.why = None
        self.tried = False

    def get(self):
        if self.tried:
            return self.nv, self.handle, self.why
        self.tried = True
        try:
            import pynvml  # nvidia-ml-py
        except ImportError:
            self.why = "nvidia-ml-py not installed (pip install 'rtbench[cuda12]')"
            return None, None, self.why
        try:
            pynvml.nvmlInit()
            self.nv, self.handle = pynvml, _device_handle(pynvml)
        except Exception as e:  # noqa: BLE001  no driver, no GPU: a CPU machine
            self.why = f"NVML: {type(e).__name__}: {str(e).strip()[:120]}"
            self.nv = self.handle = None
        return self.nv, self.handle, self.why


def _device_handle(nv):
    """The NVML handle of the GPU CUDA calls device 0 (NVML counts GPUs in PCI order, CUDA fastest
    first and through CUDA_VISIBLE_DEVICES): by PCI bus id where cupy can tell it."""
    try:
        import cupy

        bus = cupy.cuda.Device(0).pci_bus_id
        return nv.nvmlDeviceGetHandleByPciBusId(bus.encode() if isinstance(bus, str) else bus)
    except Exception:  # noqa: BLE001  no cupy: the first visible device by index
        vis = os.environ.get("CUDA_VISIBLE_DEVICES", "").split(",")[0].strip()
        return nv.nvmlDeviceGetHandleByIndex(int(vis) if vis.isdigit() else 0)


_nvml = _Nvml()


def reasons(mask: int) -> list[str]:
    return [name for bit, name in THROTTLE_BITS.items() if mask & bit]


SMI_FIELDS = {"sm_mhz": "clocks.sm", "mem_mhz": "clocks.mem", "sm_max_mhz": "clocks.max.sm", "power_w": "power.draw",
              "power_limit_w": "enforced.power.limit", "temperature_c": "temperature.gpu",
              "throttle_mask": "clocks_throttle_reasons.active"}


def _smi_state(smi: str) -> dict:
    """The same figures from nvidia-smi (a subprocess: tens of ms), where the binding is missing."""
    import subprocess

    sel = os.environ.get("CUDA_VISIBLE_DEVICES", "").split(",")[0].strip() or "0"
    try:
        r = subprocess.run([smi, f"--query-gpu={','.join(SMI_FIELDS.values())}", "--format=csv,noheader,nounits",
                            "-i", sel], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError) as e:
        return {"unavailable": f"nvidia-smi: {type(e).__name__}"}
    vals = [v.strip() for v in r.stdout.strip().splitlines()[0].split(",")] if r.returncode == 0 and r.stdout.strip() else []
    if len(vals) != len(SMI_FIELDS):
        return {"unavailable": f"nvidia-smi: {(r.stderr or r.stdout).strip()[:120] or 'no output'}"}
    out = {}
    for k, v in zip(SMI_FIELDS, vals):
        try:
            out[k] = int(v, 16) if k == "throttle_mask" else float(v)
        except ValueError:  # "[N/A]", "[Not Supported]"
            out[k] = None
    out["throttle_reasons"] = reasons(out["throttle_mask"]) if out["throttle_mask"] is not None else None
    out["source"] = "nvidia-smi"
    return out


def gpu_state(nvml=None) -> dict:
    """SM and memory clocks (MHz, and the SM's maximum), power draw and limit (W), temperature (C),
    throttle reasons; ``{"unavailable": why}`` without NVML or a GPU. Without nvidia-ml-py but with
    nvidia-smi on the PATH (a bare GPU machine), nvidia-smi's same figures."""
    nv, h, why = (nvml or _nvml).get()
    if nv is None:
        import shutil

        smi = shutil.which("nvidia-smi") if nvml is None and why and "not installed" in why else None
        return _smi_state(smi) if smi else {"unavailable": why}
    out = {"source": "nvml"}

    def q(key, f, *a, scale=1):
        try:
            v = f(h, *a)
            out[key] = v / scale if scale != 1 else v
        except Exception:  # noqa: BLE001  a query this GPU or driver does not support
            out[key] = None

    q("sm_mhz", nv.nvmlDeviceGetClockInfo, nv.NVML_CLOCK_SM)
    q("mem_mhz", nv.nvmlDeviceGetClockInfo, nv.NVML_CLOCK_MEM)
    q("sm_max_mhz", nv.nvmlDeviceGetMaxClockInfo, nv.NVML_CLOCK_SM)
    q("power_w", nv.nvmlDeviceGetPowerUsage, scale=1000)
    q("power_limit_w", nv.nvmlDeviceGetEnforcedPowerLimit, scale=1000)
    q("temperature_c", nv.nvmlDeviceGetTemperature, nv.NVML_TEMPERATURE_GPU)
    get_reasons = getattr(nv, "nvmlDeviceGetCurrentClocksEventReasons", None) or \
        getattr(nv, "nvmlDeviceGetCurrentClocksThrottleReasons", None)
    mask = None
    if get_reasons is not None:
        try:
            mask = int(get_reasons(h))
        except Exception:  # noqa: BLE001
            mask = None
    out["throttle_mask"] = mask
    out["throttle_reasons"] = reasons(mask) if mask is not None else None
    return out


def snapshot(gpu: bool = True) -> dict:
    """The machine's state now (one of a cell's two: "start" and "end")."""
    return {"time": round(time.time(), 3), "cpu": cpu_state(), "gpu": gpu_state() if gpu else {"unavailable": "not asked"}}


def throttled(state: dict | None) -> list[str]:
    """The slowdown reasons in a cell's state ({"start": snapshot, "end": snapshot}), sorted."""
    out = set()
    for snap in (state or {}).values():
        if isinstance(snap, dict):
            out |= set((snap.get("gpu") or {}).get("throttle_reasons") or []) & SLOWDOWNS
    return sorted(out)


# RT cores by architecture (compute capability): Turing (7.5), Ampere's graphics parts (8.6),
# Ada (8.9) and Blackwell's graphics parts (12.x) have them; the data-centre parts of Volta (7.0),
# Ampere (8.0), Hopper (9.0) and Blackwell (10.x) and Jetson Orin (8.7) have none.
RT_CORES_BY_CC = {"7.0": False, "7.2": False, "7.5": True, "8.0": False, "8.6": True, "8.7": False, "8.9": True,
                  "9.0": False, "10.0": False, "10.3": False, "12.0": True, "12.1": True}


def rt_cores(gpu: dict | None) -> tuple[bool | None, str]:
    """(whether the GPU has RT cores, why we say so) from the run's GPU facts (metadata's
    machine.gpu): its compute capability; None where that is not known."""
    if not gpu:
        return None, "no GPU in this run"
    cc = str(gpu.get("compute_capability") or "")
    has = RT_CORES_BY_CC.get(cc)
    if has is None:
        major = cc.split(".")[0]
        has = {"5": False, "6": False}.get(major)  # Maxwell and Pascal: none
    if has and cc == "7.5" and re.search(r"GTX 16", str(gpu.get("gpu", ""))):
        has = False  # Turing without RT cores (TU116/TU117)
    if has is None:
        return None, f"compute capability {cc or '?'}: not known here"
    return has, f"compute capability {cc}"


# Data-centre GPUs without RT cores, by name (where a run's GPU facts lack the compute capability)
NO_RT_CORES_NAMES = re.compile(r"\b(H100|H200|GH200|H800|H20|A100|A800|A30|V100|P100|B100|B200|GB200)\b")


def optix_caveat(gpu: dict | None) -> str | None:
    """The line every OptiX figure carries on a GPU without RT cores, named from the run's GPU
    (metadata's machine.gpu); None where it has them or is not known to lack them."""
    has, _ = rt_cores(gpu)
    name = str((gpu or {}).get("gpu") or "")
    if has is None and NO_RT_CORES_NAMES.search(name):
        has = False
    if has is not False:
        return None
    short = NO_RT_CORES_NAMES.search(name)
    return f"{short.group(1) if short else name or 'this GPU'} has no RT cores: OptiX runs its software traversal there"
