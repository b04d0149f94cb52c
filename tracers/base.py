"""The one interface every backend implements: prepare a scene, trace rays, render a frame."""

from __future__ import annotations

import time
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


@dataclass
class Prepared:
    """A scene made ready for one backend; ``timings`` holds build/upload ms."""

    scene: object
    data: object
    timings: dict = field(default_factory=dict)
    bvh_stats: dict = field(default_factory=dict)


class Backend:
    name = "?"
    kind = "cpu"  # or "gpu"
    counts = False  # whether Hits carry per-ray node/triangle counters

    def describe(self) -> dict:
        """Versions and device, for metadata and `rtbench backends`."""
        return {}

    def prepare(self, scene, bvh=None, builder: str = "binned") -> Prepared:
        raise NotImplementedError

    def trace(self, prep: Prepared, origins, dirs, tmax=None) -> Hits:
        raise NotImplementedError

    def occluded(self, prep: Prepared, origins, dirs, tmax) -> np.ndarray:
        raise NotImplementedError

    def render(self, prep: Prepared, camera, width: int, height: int, rows=None) -> Frame:
        """The frame of ``camera`` at width x height; with ``rows=(y0, y1)`` only those image rows
        (the same rays as in the full frame, so a split frame reassembles byte for byte)."""
        raise NotImplementedError

    def warm_up(self) -> None:
        """One triangle prepared, rendered and shadow-traced, so that the one-time costs of the
        process (context, module or pipeline compilation, first allocations) land here, not in
        the first scene's build_ms/mem_bytes or its first frame."""
        from rtbench.core.camera import frame
        from rtbench.core.scenes import from_arrays

        s = from_arrays("warm-up", [[-1, -1, 0], [1, -1, 0], [0, 1, 0]], [[0, 1, 2]])
        prep = self.prepare(s)
        self.render(prep, frame(s, 8, 8), 8, 8)
        self.occluded(prep, np.zeros((1, 3), np.float32), np.array([[0, 0, 1]], np.float32), np.ones(1, np.float32))

    def close(self) -> None:
        pass


class Timer:
    def __enter__(self):
        self.t0 = time.perf_counter()
        return self

    def __exit__(self, *a):
        self.ms = (time.perf_counter() - self.t0) * 1e3
