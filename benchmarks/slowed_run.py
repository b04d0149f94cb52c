"""`rtbench ...` with one backend really slowed down, for compare-runs' acceptance check (issue 15):
each frame of BACKEND busy-waits for FACTOR-1 of its own frame time, and the wait is part of the
frame's time (a CPU backend's frame_ms is wall time: numba, embree). Everything else is the plain CLI.

    python benchmarks/slowed_run.py numba=1.10 -- run a2-objects --quick --rounds 3 --out results/gpu-rounds-slow
"""

from __future__ import annotations

import sys
import time


def slow(backend: str, factor: float):
    from rtbench import tracers

    cls = tracers._load(backend)[0]
    if cls is None:
        raise SystemExit(f"slowed_run: backend {backend!r} cannot be loaded here")
    if cls.kind != "cpu":
        raise SystemExit(f"slowed_run: {backend} is a GPU backend: its frame time is GPU time, which a wait on the "
                         "host does not lengthen; slow a CPU backend (numba, embree)")
    real = cls.render

    def render(self, *a, **k):
        fr = real(self, *a, **k)
        ms = float(fr.timings["frame_ms"])
        t0 = time.perf_counter()
        while (time.perf_counter() - t0) * 1e3 < (factor - 1) * ms:
            pass
        fr.timings["frame_ms"] = ms + (time.perf_counter() - t0) * 1e3
        return fr

    cls.render = render


def main(argv):
    if "--" not in argv or "=" not in argv[0]:
        raise SystemExit(__doc__)
    backend, factor = argv[0].split("=")
    slow(backend, float(factor))
    from rtbench.cli import main as cli

    return cli(argv[argv.index("--") + 1:])


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
