"""Shared pieces of the CUDA backends: the module loader, availability, device facts, errors.

Only this package imports cupy, and only when a CUDA backend is asked for.
"""

from __future__ import annotations

import functools
import os
import re
from pathlib import Path

from rtbench.core.errors import RtbenchError

HERE = Path(__file__).parent
NVRTC_OPTIONS = ("--std=c++17", "-DRTBENCH_NVRTC")


def unavailable() -> str | None:
    """None when cupy and a CUDA GPU are usable here, else a one-line reason."""
    try:
        import cupy
    except ImportError:
        return "needs cupy (pip install 'rtbench[cuda12]' or 'rtbench[cuda13]')"
    try:
        n = cupy.cuda.runtime.getDeviceCount()
    except Exception as e:  # cupy raises CUDARuntimeError, or fails to find libcuda
        return f"no usable CUDA GPU ({str(e).splitlines()[0][:120]})"
    if n == 0:
        return "no CUDA GPU found"
    try:
        props = cupy.cuda.runtime.getDeviceProperties(cupy.cuda.runtime.getDevice())
        name = props["name"].decode() if isinstance(props["name"], bytes) else str(props["name"])
        return capability_problem(int(props["major"]), int(props["minor"]), name)
    except Exception as e:  # noqa: BLE001  a driver that cannot even say what it is
        return f"no usable CUDA GPU ({str(e).splitlines()[0][:120]})"


MIN_CAPABILITY = (7, 0)  # warp-synchronous intrinsics (__shfl_sync, __activemask) in fast.cu: Volta on


def capability_problem(major: int, minor: int, name: str = "the GPU") -> str | None:
    """None when the kernels run on a GPU of this compute capability, else why not."""
    if (major, minor) < MIN_CAPABILITY:
        return (f"needs compute capability {MIN_CAPABILITY[0]}.{MIN_CAPABILITY[1]} or newer; "
                f"{name} has {major}.{minor}")
    return None


_INCLUDE = re.compile(r'\s*#\s*include\s+"([^"]+)"')


def source(name: str) -> str:
    """A .cu file's text with the project's headers inlined and a #line marker per file, so
    compiler messages name the real file and line."""
    path = HERE / name
    out = [f'#line 1 "{path.name}"']
    for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        m = _INCLUDE.match(line)
        if m:  # a trailing comment is allowed: NVRTC would not find the header itself
            out.append(source(m.group(1)))
            out.append(f'#line {i + 1} "{path.name}"')
        else:
            out.append(line)
    return "\n".join(out)


def defines(name: str) -> tuple:
    """The -D options a .cu file always needs, made from the Python tables that define them
    (effects_mega.cu: rtbench.core.effects.TABLE). Every compiler of these files passes them:
    load_module, tests/test_cuda_compile.py, scripts/gpu_check.py."""
    if name == "effects_mega.cu":
        from rtbench.core.effects import kernel_defines

        return tuple(f"-D{k}={v}" for k, v in kernel_defines().items())
    return ()


@functools.lru_cache(maxsize=None)
def load_module(name: str, options: tuple = ()):
    """A cupy.RawModule of a .cu file beside this one (with its defines()), compiled once per
    process (cupy also caches the binary on disk)."""
    import cupy

    from rtbench.core import compiling

    try:
        mod = cupy.RawModule(code=source(name), options=NVRTC_OPTIONS + defines(name) + tuple(options))
        if hasattr(mod, "compile"):  # cupy >= 10; else it compiles at its first get_function
            with compiling.section(announce_after=1.0):  # NVRTC on a first run; cupy's disk cache after
                mod.compile()
        return mod
    except cupy.cuda.compiler.CompileException as e:
        raise RtbenchError(f"{name}: CUDA compile failed: {str(e).splitlines()[0]}") from None


def device_info(device_id: int = 0) -> dict:
    import cupy

    props = cupy.cuda.runtime.getDeviceProperties(device_id)
    name = props["name"].decode() if isinstance(props["name"], bytes) else props["name"]
    sms = props["multiProcessorCount"]
    clock_khz = props.get("clockRate", 0)
    cc = f"{props['major']}.{props['minor']}"
    # FP32 lanes per SM: 128 on sm_86/89/90 (and 8.x consumer parts), 64 on sm_80 and sm_70.
    lanes = 64 if (props["major"], props["minor"]) in ((7, 0), (7, 5), (8, 0)) else 128
    free, total = cupy.cuda.runtime.memGetInfo()
    return {
        "gpu": name,
        "compute_capability": cc,
        "sms": sms,
        "clock_mhz": clock_khz / 1e3,
        "memory_bytes": int(total),
        "memory_free_bytes": int(free),
        "fp32_peak_gflops": 2.0 * lanes * sms * clock_khz / 1e6,
        "driver": cupy.cuda.runtime.driverGetVersion(),
        "nvidia_driver": _nvidia_driver(),
        "cuda_runtime": cupy.cuda.runtime.runtimeGetVersion(),
        "cupy": cupy.__version__,
    }


def _nvidia_driver() -> str | None:
    """The kernel driver's version as nvidia-smi prints it (cupy only knows the CUDA API level)."""
    import subprocess

    try:
        r = subprocess.run(["nvidia-smi", "--query-gpu=driver_version", "--format=csv,noheader"],
                           capture_output=True, text=True, timeout=10)
        return r.stdout.splitlines()[0].strip() if r.returncode == 0 and r.stdout else None
    except (OSError, subprocess.SubprocessError):
        return None


# Host arrays this big go up through pinned staging buffers: a pageable copy runs at ~6 GB/s (the
# driver stages it through its own small pinned buffers, one at a time: 211 ms for a 71M-triangle
# scene's 1.3 GB); two pinned buffers, one filled on the host while the other's async copy runs,
# go at the slower of PCIe and the host's memcpy. Each buffer STAGE_BYTES, held for the process
# (staging(): 128 MB a device, whatever the array's size).
STAGE_BYTES = 64 << 20
STAGE_MIN = 2 * STAGE_BYTES  # smaller arrays: one pageable copy (the staging would not pay)
# host threads filling a buffer (numpy's copy releases the GIL). Measured on the 16-core GPU host,
# 1.3 GB (a 71M-triangle scene) into the held buffers: 4 threads 8.8-10.8 GB/s, 8 12.1-13.5,
# 16 15.3-16.6 (host memcpy alone 5.7 GB/s on one thread, 28.5 on 16; pinned H2D 45-49)
STAGE_THREADS = max(1, min(16, os.cpu_count() or 1))


def stage_chunks(nbytes: int, chunk: int = STAGE_BYTES) -> list:
    """(offset, size) of each piece of an nbytes upload: whole chunks, then the rest."""
    if chunk <= 0:
        raise ValueError("chunk must be positive")
    return [(o, min(chunk, nbytes - o)) for o in range(0, nbytes, chunk)]


def staged_copy(src, bufs, send, wait, record, fill=None, chunk: int = STAGE_BYTES) -> int:
    """The double-buffered upload of src (a flat uint8 array): chunk i goes through bufs[i % len(bufs)]
    (flat uint8, >= chunk bytes each): wait(b) for that buffer's previous send to finish, fill it
    on the host, send(b, offset, size) (asynchronous), record(b). Returns the chunks sent. The
    device calls are arguments, so the arithmetic is tested on the CPU."""
    fill = fill or (lambda dst, s: np_copy(dst, s))
    chunks = stage_chunks(src.nbytes, chunk)
    for i, (off, size) in enumerate(chunks):
        b = i % len(bufs)
        wait(b)
        fill(bufs[b][:size], src[off:off + size])
        send(b, off, size)
        record(b)
    return len(chunks)


def np_copy(dst, src, threads: int = 1) -> None:
    """dst[:] = src, split over threads (each numpy copy releases the GIL)."""
    import numpy as np

    if threads <= 1 or src.nbytes < (4 << 20):
        np.copyto(dst, src)
        return
    step = -(-src.nbytes // threads)
    parts = [(o, min(o + step, src.nbytes)) for o in range(0, src.nbytes, step)]
    list(_pool(threads).map(lambda ab: np.copyto(dst[ab[0]:ab[1]], src[ab[0]:ab[1]]), parts))


@functools.lru_cache(maxsize=None)
def _pool(threads: int):
    from concurrent.futures import ThreadPoolExecutor

    return ThreadPoolExecutor(threads, thread_name_prefix="rtbench-stage")


@functools.lru_cache(maxsize=None)
def staging(device_id: int):
    """The device's two pinned staging buffers, held for the process (a lock, the cupy pinned
    pointers, their numpy views); None where pinned memory cannot be had. Allocating them costs
    ~20 ms a buffer (cudaHostAlloc maps and locks every page), once: kept out of cupy's pinned
    pool's reach, a scene's upload never pays it again (FastBackend.warm_up makes them)."""
    import threading

    import cupy
    import numpy as np

    try:
        mems = [cupy.cuda.alloc_pinned_memory(STAGE_BYTES) for _ in range(2)]
    except (cupy.cuda.memory.OutOfMemoryError, cupy.cuda.runtime.CUDARuntimeError):
        return None
    return threading.Lock(), mems, [np.ndarray((STAGE_BYTES,), np.uint8, buffer=m) for m in mems]


def _upload_staged(a, what: str):
    """a (C-contiguous numpy, >= STAGE_MIN bytes) on the device through the device's two pinned
    buffers (staging()); None where pinned memory cannot be had (the caller sends it pageable)."""
    import ctypes

    import cupy
    import numpy as np

    st = staging(cupy.cuda.Device().id)
    if st is None:
        return None
    lock, mems, bufs = st
    dst = alloc(a.shape, a.dtype, what)
    stream = cupy.cuda.get_current_stream()
    evs = [None, None]

    def wait(b):
        if evs[b] is not None:
            evs[b].synchronize()

    def send(b, off, size):
        (dst.data + off).copy_from_host_async(ctypes.c_void_p(mems[b].ptr), size, stream)

    def record(b):
        evs[b] = cupy.cuda.Event(block=False, disable_timing=True)
        evs[b].record(stream)

    with lock:  # one upload at a time through a device's buffers
        staged_copy(a.reshape(-1).view(np.uint8), bufs, send, wait, record,
                    fill=lambda d, s: np_copy(d, s, STAGE_THREADS))
        for e in evs:  # the buffers are free for the next upload: nothing may still read them
            if e is not None:
                e.synchronize()
    return dst


def to_device(arr, what: str):
    """cupy.asarray with an out-of-memory error that says how much was needed; a host array of
    STAGE_MIN bytes or more goes through pinned staging buffers (same bytes, PCIe speed)."""
    import cupy
    import numpy as np

    try:
        if isinstance(arr, np.ndarray) and arr.nbytes >= STAGE_MIN:
            out = _upload_staged(np.ascontiguousarray(arr), what)
            if out is not None:
                return out
        return cupy.asarray(arr)
    except cupy.cuda.memory.OutOfMemoryError:
        free, total = cupy.cuda.runtime.memGetInfo()
        raise RtbenchError(
            f"GPU out of memory uploading {what}: needs {arr.nbytes / 2**20:.1f} MiB, "
            f"{free / 2**20:.1f} MiB free of {total / 2**20:.1f} MiB"
        ) from None


def alloc(shape, dtype, what: str):
    import cupy
    import numpy as np

    try:
        return cupy.empty(shape, dtype)
    except cupy.cuda.memory.OutOfMemoryError:
        need = int(np.prod(shape)) * np.dtype(dtype).itemsize
        free, total = cupy.cuda.runtime.memGetInfo()
        raise RtbenchError(
            f"GPU out of memory allocating {what}: needs {need / 2**20:.1f} MiB, "
            f"{free / 2**20:.1f} MiB free of {total / 2**20:.1f} MiB"
        ) from None


def block_shape(block) -> tuple[int, int]:
    """A backend's 2D thread block (bx, by), checked: whole positive sides, bx * by <= 1024."""
    try:
        bx, by = (int(v) for v in block)
    except (TypeError, ValueError):
        raise RtbenchError(f"block must be two whole numbers (bx, by), got {block!r}") from None
    if bx <= 0 or by <= 0 or bx * by > 1024:
        raise RtbenchError(f"block {bx}x{by}: each side must be positive and bx*by <= 1024")
    return bx, by


def row_range(rows, height: int) -> tuple[int, int]:
    """The (y0, y1) band of a render(rows=...) call, checked against the image."""
    if rows is None:
        return 0, height
    try:
        y0, y1 = (int(r) for r in rows)
    except (TypeError, ValueError):
        raise RtbenchError(f"rows must be (first, end), got {rows!r}") from None
    if not 0 <= y0 < y1 <= height:
        raise RtbenchError(f"rows {y0}..{y1} not inside the image's 0..{height}")
    return y0, y1


def upload_rays(origins, dirs, tmax):
    """Rays to the GPU as float32 (N, 3) origins and directions and (N,) tmax (inf when None)."""
    import numpy as np

    o = np.ascontiguousarray(origins, np.float32).reshape(-1, 3)
    d = np.ascontiguousarray(dirs, np.float32).reshape(-1, 3)
    n = len(o)
    if d.shape != o.shape:
        raise RtbenchError(f"origins {o.shape} and directions {d.shape} differ in shape")
    tm = np.full(n, np.inf, np.float32) if tmax is None else np.array(np.broadcast_to(tmax, (n,)), np.float32)
    return to_device(o, f"{n} ray origins"), to_device(d, f"{n} ray directions"), to_device(tm, "ray tmax")


GATE_CYCLES = 200_000  # about 0.1 ms at H100 clocks: longer than enqueueing one frame's launches


def gate(cycles: int = GATE_CYCLES) -> None:
    """Queue util.cu's GPU-side wait: work launched behind it, between two events, is timed on
    the GPU alone (the host's launch overhead and argument packing fall inside the wait)."""
    import numpy as np

    load_module("util.cu").get_function("gate")((1,), (1,), (np.int64(cycles),))


def events():
    """A start and an end CUDA event: every GPU time rtbench reports is measured between two."""
    import cupy

    return cupy.cuda.Event(), cupy.cuda.Event()


def gpu_ms(start, end) -> float:
    """Milliseconds between two recorded events, once the end one has happened."""
    import cupy

    end.synchronize()
    return float(cupy.cuda.get_elapsed_time(start, end))


def timed(launch, cycles: int = GATE_CYCLES) -> float:
    """GPU milliseconds of launch() (one or more kernel launches on the current stream): queued
    behind the gate, between two events, so the host's launch overhead is not in the time."""
    start, end = events()
    gate(cycles)
    start.record()
    launch()
    end.record()
    return gpu_ms(start, end)
