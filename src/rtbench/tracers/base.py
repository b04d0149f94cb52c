"""The one interface every backend implements: prepare a scene, trace rays, render a frame."""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np


@dataclass
class Hits:
    """Closest hits of N rays. Misses: t = inf, tri = -1. Counters per ray where a backend has them."""

    t: np.ndarray  # (N,) float32
    tri: np.ndarray  # (N,) int32, original triangle id
    u: np.ndarray  # (N,) float32
    v: np.ndarray  # (N,) float32
    nodes_visited: np.ndarray | None = None  # (N,) int32
    tris_tested: np.ndarray | None = None  # (N,) int32
    trace_ms: float = 0.0  # time of the trace itself (GPU time for GPU backends)


@dataclass
class Frame:
    """One rendered frame: primary rays, Lambert shading, a hard shadow ray per lit hit."""

    image: np.ndarray  # (H, W, 3) uint8
    rays: int  # primary + shadow rays traced
    timings: dict = field(default_factory=dict)  # ms: frame (kernel/trace), end_to_end, download ...
    counters: dict = field(default_factory=dict)  # sums: nodes_visited, tris_tested, hits, shadow_rays
    heat: np.ndarray | None = None  # (H, W) per-pixel nodes visited + triangles tested, if counted


class LazyStats(Mapping):
    """A BVH's statistics (SAH cost, depth, bytes ...), computed on first use: they describe the
    tree for the tables, and a first frame must not wait for them (225 ms of prepare at 71M
    triangles on an H100 when they were computed inside it)."""

    def __init__(self, compute):
        self._compute, self._d = compute, None

    def _get(self) -> dict:
        if self._d is None:
            self._d, self._compute = dict(self._compute()), None
        return self._d

    def __getitem__(self, k):
        return self._get()[k]

    def __iter__(self):
        return iter(self._get())

    def __len__(self):
        return len(self._get())

    def __repr__(self):
        return f"LazyStats({self._d!r})" if self._d is not None else "LazyStats(<not computed yet>)"


@dataclass
class Prepared:
    """A scene made ready for one backend; ``timings`` holds build/upload ms."""

    scene: object
    data: object
    timings: dict = field(default_factory=dict)
    bvh_stats: Mapping = field(default_factory=dict)  # a dict, or LazyStats


class Backend:
    """A tracer behind rtbench. What is true of a backend is declared here, as class attributes
    with defaults that a subclass overrides; rtbench reads these and never tests a backend's name.
    Register one by a line in rtbench.tracers.REGISTRY or an entry point in the group
    ``rtbench.backends`` (README, "Extending rtbench")."""

    name = "?"
    kind = "cpu"  # "cpu" or "gpu": where it traces; a GPU backend's frame_ms is GPU time
    # Builds its own acceleration structure from the triangles (Embree, OptiX, Warp): callers
    # build no rtbench BVH for it, and prepare() ignores one passed. False: prepare() takes the
    # rtbench.core.bvh BVH it is given (and builds one itself when given none).
    own_bvh = False
    # BVH builders it runs on its own device when given no BVH: prepare(scene, builder=NAME)
    device_builders: tuple = ()
    requires: tuple = ()  # distributions it needs ("a|b": either); named by `rtbench backends`
    # Top-level modules whose exceptions mean the device or its library failed under us (a lost
    # GPU, a failed launch): the CLI prints those as one line instead of a traceback.
    error_modules: tuple = ()
    # Optional abilities, each off unless declared:
    counts = False  # Hits and Frame.counters carry per-ray nodes_visited / tris_tested
    counts_switch = False  # has a ``count`` flag: False keeps counting launches out of timed frames
    block_shape = False  # has a settable ``block = (bx, by)``: its frame kernel's thread block
    native_refine = False  # render_refined() is its own coarse to fine (else the host pipeline)
    split_gpus = False  # a frame can be split by rows across a host's GPUs (rtbench.multigpu)
    split_rows = False  # render(rows=(y0, y1)) renders only those rows, byte for byte the full frame's
    timed_occlusion = False  # occluded() sets last_occluded_ms: the GPU time of its launch
    # rtbench.tracers.get() calls warm_up() on the new backend (a backend may warm in __init__)
    warm_when_made = False
    # Effects (rtbench.core.effects, issue 17): render_effects() runs their frame on its device
    # (every bounce's rays made, traced and shaded there); else the host pipeline runs it through
    # trace/occluded. effects_unsupported: effect -> why not, one line each ({}: it does them all).
    effects_device = False
    effects_unsupported: dict = {}
    # trace_device / occluded_device: rays already in device arrays (cupy), traced in place and
    # answered in device arrays (the effects' device wavefront; rtbench.race's race by ray type)
    device_trace = False
    device_timing = "cuda events (gated launch)"  # how trace_device's ms is measured, in words
    # What its BVH layout reads from memory per node visited (rtbench profile's summary); "" none
    memory_note = ""
    # Traverses on the GPU's RT cores where the GPU has them (else in software on the SMs, as
    # every other GPU backend does always): the report says which on the run's GPU
    rt_cores = False

    last_occluded_ms: float | None = None
    last_launches: list | None = None  # GPU ms per launch of the last timed work, where it sees them
    CONTRACT = ("kind", "own_bvh", "device_builders", "requires", "error_modules", "counts", "counts_switch", "block_shape",
                "native_refine", "split_gpus", "split_rows", "timed_occlusion", "effects_device",
                "effects_unsupported", "device_trace")

    @classmethod
    def unavailable(cls) -> str | None:
        """None when it can run here, else a one-line reason (a missing package, no GPU).
        Called once per process, before the first instance is made."""
        return None

    def describe(self) -> dict:
        """Versions and device, for metadata and `rtbench backends`."""
        return {}

    def kernel_attributes(self) -> dict:
        """Per compiled kernel: registers, spills, shared memory (GPU backends that compile
        their own kernels); {} when it has none to report."""
        return {}

    def prepare(self, scene, bvh=None, builder: str = "binned") -> Prepared:
        raise NotImplementedError

    def trace(self, prep: Prepared, origins, dirs, tmax=None) -> Hits:
        raise NotImplementedError

    def occluded(self, prep: Prepared, origins, dirs, tmax) -> np.ndarray:
        raise NotImplementedError

    def trace_device(self, prep: Prepared, origins, dirs, tmax=None, any_hit: bool = False, timed_: bool = True):
        """Closest hits (or, with ``any_hit``, occlusion) of rays in device arrays ((N, 3)
        origins and directions, (N,) tmax; only where ``device_trace``): (t, tri, ms), t and tri
        device arrays (misses: t = inf, tri = -1; any_hit: t None, tri 0 where occluded), ms the
        GPU time of its launch by CUDA events when ``timed_`` (else 0, nothing waited for)."""
        raise NotImplementedError(f"backend '{self.name}' traces host arrays only")

    def occluded_device(self, prep: Prepared, origins, dirs, tmax, timed_: bool = True):
        """Occlusion of rays in device arrays: (bool device array, ms as trace_device's)."""
        _, tri, ms = self.trace_device(prep, origins, dirs, tmax, True, timed_)
        return tri >= 0, ms

    def render(self, prep: Prepared, camera, width: int, height: int, rows=None) -> Frame:
        """The frame of ``camera`` at width x height; with ``rows=(y0, y1)`` only those image rows
        (the same rays as in the full frame, so a split frame reassembles byte for byte)."""
        raise NotImplementedError

    def render_view(self, prep: Prepared, camera, width: int, height: int):
        """One frame for the live view (rtbench.view): (image, frame_ms). The image may stay where
        the backend made it: a GPU backend returns its device array ((H, W, 3) or (H, W, 4) uint8,
        the 4th byte ignored), downloaded once, by the view's encoder. Default: render()'s image."""
        fr = self.render(prep, camera, width, height)
        return fr.image, float(fr.timings["frame_ms"])

    def render_refined(self, prep: Prepared, camera, width: int, height: int, step: int = 4, tol: int = 12) -> dict:
        """Coarse to fine natively (only where ``native_refine``): the dict of
        rtbench.core.refine.render_refined."""
        raise NotImplementedError(f"backend '{self.name}' has no native coarse to fine")

    def render_effects(self, prep: Prepared, camera, width: int, height: int, settings, record: bool = False,
                       rows=None, timed_: bool = False) -> dict:
        """The effects frame on its device (only where ``effects_device``): {'result':
        rtbench.core.effects.Result, 'frame_ms'}."""
        raise NotImplementedError(f"backend '{self.name}' renders effects through the host pipeline")

    def set_options(self, **opts) -> dict:
        """Set the declared switches among ``opts``: ``count`` where ``counts_switch``, ``block``
        where ``block_shape``; a backend without a switch keeps its behaviour (nothing to turn).
        Returns the previous values of those set, for ``set_options(**old)`` to restore."""
        from rtbench.core.errors import RtbenchError

        have = {"count": self.counts_switch, "block": self.block_shape}
        old = {}
        for k, v in opts.items():
            if k not in have:
                raise RtbenchError(f"unknown backend option '{k}'; valid: {', '.join(have)}")
            if have[k]:
                old[k] = getattr(self, k)
                setattr(self, k, v)
        return old

    def warm_up(self) -> None:
        """One triangle prepared, rendered and shadow-traced, so that the one-time costs of the
        process (context, module or pipeline compilation, first allocations) land here, not in
        the first scene's build_ms/mem_bytes or its first frame."""
        self._warm_up_frame()

    def _warm_up_frame(self, scene=None, **prepare) -> Prepared:
        """warm_up's work: one triangle (or ``scene``, another small one) prepared with ``prepare``'s
        options (a builder of the backend's own), rendered and shadow-traced; returns its Prepared
        for a backend that warms more on it."""
        from rtbench.core.camera import frame
        from rtbench.core.scenes import from_arrays

        s = scene or from_arrays("warm-up", [[-1, -1, 0], [1, -1, 0], [0, 1, 0]], [[0, 1, 2]])
        prep = self.prepare(s, **prepare)
        self.render(prep, frame(s, 8, 8), 8, 8)
        self.occluded(prep, np.zeros((1, 3), np.float32), np.array([[0, 0, 1]], np.float32), np.ones(1, np.float32))
        return prep

    def close(self) -> None:
        pass


class OnDevice:
    """An image left where a backend made it, fetched on .get() (the view's encoder calls it
    once, timing the download): ``fetch`` returns the host array."""

    def __init__(self, fetch):
        self.fetch = fetch

    def get(self) -> np.ndarray:
        return self.fetch()


class Timer:
    def __enter__(self):
        self.t0 = time.perf_counter()
        return self

    def __exit__(self, *a):
        self.ms = (time.perf_counter() - self.t0) * 1e3
