"""One frame split across several GPUs: the thesis's outlook ("split the image and use several
GPUs, each computing a part").

The image is cut into row bands (aligned to the 16-row thread blocks); band b goes to device
b mod N, so with more bands than devices every device gets a strip from the top, the middle
and the bottom, which evens out the cost of a model in the middle of the frame. Each device
holds its own copy of the scene (one backend instance prepared inside that device's context)
and renders its bands with ``Backend.render(rows=...)``: the same rays as the whole frame, so
the assembled image equals the one-device image byte for byte. With ``balance="adaptive"`` the
cuts follow the previous frame's band times instead, so that every device gets the same work.

Devices run concurrently, one host thread each (cupy makes a device current per thread and
releases the GIL while it waits on the GPU). For tests a CPU backend can fake N devices: N
backend instances, run one after the other (numba's parallel loops are not re-entrant).
"""

from __future__ import annotations

import contextlib
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from .core.errors import RtbenchError
from rtbench.tracers.base import Frame

ROW_ALIGN = 16  # the thesis's 16x16 blocks: a band boundary never cuts a block row
BALANCE = ("static", "adaptive")


@dataclass
class SplitFrame(Frame):
    """A Frame assembled from bands; ``devices`` has one entry per device used."""

    devices: list = field(default_factory=list)


def gpu_count() -> int:
    """CUDA devices visible here (0 without cupy or a driver)."""
    try:
        import cupy

        return int(cupy.cuda.runtime.getDeviceCount())
    except Exception:  # no cupy, no driver, no device: all mean "none"
        return 0


def parse_gpus(spec, available: int) -> int:
    """``N`` or ``all`` -> a device count in 1..available."""
    s = str(spec).strip().lower()
    if s == "all":
        if available < 1:
            raise RtbenchError("--gpus all: no CUDA GPU found")
        return available
    try:
        n = int(s)
    except ValueError:
        raise RtbenchError(f"--gpus expects a number or 'all', got '{spec}'") from None
    if n < 1:
        raise RtbenchError(f"--gpus must be at least 1, got {n}")
    if n > available:
        raise RtbenchError(f"--gpus {n}: only {available} device(s) here")
    return n


def bands(height: int, n: int, align: int = ROW_ALIGN) -> list[tuple[int, int]]:
    """``n`` contiguous row bands covering 0..height, boundaries on multiples of ``align``;
    empty bands (a frame lower than n blocks) are dropped."""
    if n < 1:
        raise RtbenchError(f"need at least one band, got {n}")
    blocks = -(-height // align)
    cuts = [min(height, (blocks * i // n) * align) for i in range(n)] + [height]
    return [(a, b) for a, b in zip(cuts, cuts[1:]) if b > a]


def row_cost(prev: list[tuple[int, int]], prev_ms: list[float], height: int) -> np.ndarray:
    """Per-row cost from the times ``prev_ms`` the bands ``prev`` took (spread evenly over each
    band's rows); no row is free (empty sky still costs its rays)."""
    dens = np.zeros(height)
    for (a, b), ms in zip(prev, prev_ms):
        dens[a:b] = max(float(ms), 0.0) / max(b - a, 1)
    total = dens.sum()
    return dens + (total if total > 0 else 1.0) * 1e-3 / height


def cost_bands(cost: np.ndarray, n: int, align: int = ROW_ALIGN) -> list[tuple[int, int]]:
    """``n`` bands of about equal summed ``cost`` (one value per row), boundaries on multiples of
    ``align``, each at least one block row."""
    height = len(cost)
    blocks = -(-height // align)
    if n >= blocks:
        return bands(height, n, align)
    cum = np.concatenate([[0.0], np.cumsum(cost)])
    targets = cum[-1] * np.arange(1, n) / n
    cut_blocks = np.rint(np.searchsorted(cum, targets) / align).astype(int)
    prev_cut = 0
    for i in range(n - 1):  # each band at least one block row, room left for the rest
        cut_blocks[i] = min(max(cut_blocks[i], prev_cut + 1), blocks - (n - 1 - i))
        prev_cut = cut_blocks[i]
    cuts = [0] + [min(height, int(c) * align) for c in cut_blocks] + [height]
    return [(a, b) for a, b in zip(cuts, cuts[1:]) if b > a]


def balanced_bands(prev, prev_ms, height: int, n: int, align: int = ROW_ALIGN) -> list[tuple[int, int]]:
    """``n`` bands of equal cost by last frame's band times. The model in the middle of the
    frame costs more per row than the sky above it: equal-cost bands give every device the
    same work."""
    return cost_bands(row_cost(prev, prev_ms, height), n, align)


def assign(band_list, n_devices: int) -> list[list[tuple[int, int]]]:
    """Band b to device b mod N (interleaved: each device sees every part of the frame)."""
    return [band_list[i::n_devices] for i in range(n_devices)]


def _device_context(fake: bool, device: int):
    if fake:
        return contextlib.nullcontext()
    import cupy

    return cupy.cuda.Device(device)


class SplitRenderer:
    """A scene prepared on N devices; ``render`` gives one assembled SplitFrame.

    ``fake=True`` runs a CPU backend as N pretend devices (tests); otherwise the backend must be
    one that declares ``split_gpus`` and N at most the GPUs here. ``bands_per_device`` > 1 cuts the
    frame finer for load balance. ``options`` go to each device's backend instance through
    ``Backend.set_options`` (e.g. ``{"count": False}``: no counting launch in timed frames).
    ``concurrent`` (default: real GPUs yes, fake devices no) runs the devices in threads; fake
    devices of a backend that is safe in threads (Embree) can test that path on a CPU.
    ``balance="adaptive"`` cuts each frame from the previous frame's band times (of the same
    size) into bands of equal cost; ``"static"`` into bands of equal height.
    """

    def __init__(self, backend: str, scene, n_devices: int, builder: str = "binned", bvh=None,
                 fake: bool = False, bands_per_device: int = 1, options: dict | None = None,
                 concurrent: bool | None = None, balance: str = "static"):
        from rtbench import tracers
        from .core.bvh import build

        if n_devices < 1:
            raise RtbenchError(f"need at least one device, got {n_devices}")
        if bands_per_device < 1:
            raise RtbenchError(f"bands per device must be at least 1, got {bands_per_device}")
        self.fake = fake
        if not tracers.declared(backend, "split_rows", False):
            raise RtbenchError(f"backend '{backend}' cannot render a band of rows (split_rows), so no frame split")
        if not fake:
            _check_splits(backend)
            have = gpu_count()
            if n_devices > have:
                raise RtbenchError(f"{n_devices} GPU(s) asked for, {have} here")
        if balance not in BALANCE:
            raise RtbenchError(f"unknown balance '{balance}'; valid: {', '.join(BALANCE)}")
        self.n = n_devices
        self.bands_per_device = bands_per_device
        self.balance = balance
        self._cost: dict = {}  # (width, height, bands) -> per-row cost estimate (ms), for "adaptive"
        self.scene = scene
        # One host BVH, uploaded to every device: every copy is the same tree.
        own = tracers.declared(backend, "own_bvh", False)
        self.bvh = bvh if bvh is not None else (None if own else build(scene, builder))
        self.backends, self.preps, self.prepare_timings = [], [], []
        try:
            for i in range(n_devices):
                with _device_context(fake, i):
                    b = tracers.get(backend)
                    self.backends.append(b)
                    b.set_options(**(options or {}))
                    p = b.prepare(scene, bvh=self.bvh, builder=builder)
                self.preps.append(p)
                self.prepare_timings.append(dict(p.timings))
        except BaseException:
            self.close()
            raise
        self.name = backend
        concurrent = not fake if concurrent is None else concurrent
        self.pool = ThreadPoolExecutor(n_devices, thread_name_prefix="rtbench-gpu") if concurrent else None

    def describe(self) -> list[dict]:
        out = []
        for i, b in enumerate(self.backends):
            with _device_context(self.fake, i):
                info = {"device": i, **b.describe()}
                if not self.fake:  # a backend's describe() may name GPU 0 whatever is current
                    from rtbench.tracers.cuda import device_info

                    info.update(device_info(i))
                out.append(info)
        return out

    def _render_device(self, i, my_bands, camera, width, height):
        parts = []
        t0 = time.perf_counter()
        with _device_context(self.fake, i):
            for band in my_bands:
                parts.append((band, self.backends[i].render(self.preps[i], camera, width, height, rows=band)))
        return parts, (time.perf_counter() - t0) * 1e3

    def render(self, camera, width: int, height: int) -> SplitFrame:
        from .core.camera import check_resolution

        width, height = check_resolution(width, height)
        n_bands = self.n * self.bands_per_device
        key = (width, height, n_bands)
        cost = self._cost.get(key) if self.balance == "adaptive" else None
        band_list = cost_bands(cost, n_bands) if cost is not None else bands(height, n_bands)
        plan = assign(band_list, self.n)
        t0 = time.perf_counter()
        jobs = [(i, mine) for i, mine in enumerate(plan) if mine]
        if self.pool is None:
            done = [self._render_device(i, mine, camera, width, height) for i, mine in jobs]
        else:
            futs = [self.pool.submit(self._render_device, i, mine, camera, width, height) for i, mine in jobs]
            done = [f.result() for f in futs]
        image = np.empty((height, width, 3), np.uint8)
        heat = None
        heats = [fr.heat for parts, _ in done for _, fr in parts]
        if all(h is not None for h in heats):
            heat = np.empty((height, width), heats[0].dtype)
        counters: dict = {}
        rays = 0
        devices = []
        for (i, mine), (parts, wall_ms) in zip(jobs, done):
            dev = {"device": i, "bands": [list(b) for b, _ in parts], "rows": sum(b[1] - b[0] for b, _ in parts),
                   "wall_ms": wall_ms, "rays": 0}
            for (y0, y1), fr in parts:
                if fr.image.shape != (y1 - y0, width, 3):
                    raise RtbenchError(f"{self.name}: rows {y0}..{y1} came back as {fr.image.shape}")
                image[y0:y1] = fr.image
                if heat is not None:
                    heat[y0:y1] = fr.heat
                rays += fr.rays
                dev["rays"] += fr.rays
                for k, v in fr.counters.items():
                    counters[k] = counters.get(k, 0) + v
                for k, v in fr.timings.items():
                    dev[k] = dev.get(k, 0.0) + v
            devices.append(dev)
        total_ms = (time.perf_counter() - t0) * 1e3
        # Row costs for the next frame, averaged with the earlier estimate: a band's fixed
        # overhead (launch, download) is not proportional to its rows, and one frame's noise
        # should not swing the cuts.
        measured = row_cost([b for parts, _ in done for b, _ in parts],
                            [fr.timings.get("frame_ms", 0.0) for parts, _ in done for _, fr in parts], height)
        old = self._cost.get(key)
        self._cost[key] = measured if old is None else 0.5 * (old + measured)
        timings = {
            # The whole frame, wall clock: dispatch, every device's bands, assembly.
            "frame_ms": total_ms,
            "end_to_end_ms": total_ms,
            # The slowest device's own frame time (for GPU backends, its kernels): the split's
            # critical path without host overhead.
            "device_frame_ms_max": max(d.get("frame_ms", 0.0) for d in devices),
            "device_frame_ms_sum": sum(d.get("frame_ms", 0.0) for d in devices),
        }
        return SplitFrame(image, rays, timings, counters, heat, devices)

    def close(self) -> None:
        if getattr(self, "pool", None) is not None:
            self.pool.shutdown(wait=True)
            self.pool = None
        for i, b in enumerate(self.backends):
            with _device_context(self.fake, i):
                b.close()
        self.backends, self.preps = [], []  # the scene copies go with them

    def __enter__(self):
        return self

    def __exit__(self, *a):
        self.close()


def speedup(one_ms: float, n_ms: float) -> float | None:
    """How many times faster than one device (None if either time is missing)."""
    if not one_ms or not n_ms:
        return None
    return one_ms / n_ms


def resolve(backend: str, spec) -> int:
    """``--gpus`` for ``backend`` -> a device count (1 when not given)."""
    if spec is None:
        return 1
    _check_splits(backend)
    return parse_gpus(spec, gpu_count())


def split_backends() -> list[str]:
    """The backends that declare ``split_gpus`` (whether or not they can run here)."""
    from rtbench import tracers

    return [n for n in tracers.names() if tracers.declared(n, "split_gpus", False)]


def _check_splits(backend: str) -> None:
    from rtbench import tracers

    if not tracers.backend_class(backend).split_gpus:
        raise RtbenchError(f"--gpus splits frames for the backends that can ({', '.join(split_backends())}), "
                           f"not '{backend}'")
