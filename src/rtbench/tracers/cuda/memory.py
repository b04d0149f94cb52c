"""Does a scene fit the GPU? Checked before anything is uploaded (issue 18): a scene that does
not fit is one line saying how much it needs and how much is free, never a half-allocated scene
or an out-of-memory error from the middle of a build.

The figures are upper bounds of what prepare() allocates (the arrays' sizes as the code makes
them), not measurements; cupy's cached blocks are handed back before asking the driver.
"""

from __future__ import annotations

from rtbench.core.errors import RtbenchError

# tracers/cuda/lbvh.py at its peak: triangles 36, centroids 12, Morton keys, ids and the argsort 28,
# children/parents/ranges 24, boxes 48, counts/costs/collapse/flags 28, nodes 64, plus NODE64 and
# the leaf triangles next to what the build leaves: 340 bytes a triangle, rounded up
LBVH_BYTES_PER_TRIANGLE = 340


def free_total() -> tuple[int, int]:
    import cupy

    cupy.get_default_memory_pool().free_all_blocks()
    free, total = cupy.cuda.runtime.memGetInfo()
    return int(free), int(total)


def _gib(b: int) -> str:
    return f"{b / 2**30:.2f} GiB" if b >= 2**30 else f"{b / 2**20:.1f} MiB"


def check_fits(what: str, need: int) -> None:
    """RtbenchError (one line) when ``need`` bytes are more than the GPU has free now."""
    free, total = free_total()
    if need > free:
        raise RtbenchError(f"{what} does not fit the GPU: needs about {_gib(need)}, {_gib(free)} free of "
                           f"{_gib(total)} (nothing was allocated)")


def fast_bytes(n_triangles: int, builder: str, bvh=None) -> int:
    """Device bytes the fast backend's prepare() takes: the LBVH build's peak, or a host BVH's
    upload (triangles 36 B, BVH_NODE 32 B a node, NODE64 64 B an inner node, leaf triangles 48 B
    and the leaf order 4 B a triangle)."""
    n = int(n_triangles)
    if bvh is None and builder.startswith("lbvh"):
        return LBVH_BYTES_PER_TRIANGLE * n
    nodes = len(bvh.nodes) if bvh is not None else 2 * n
    return 36 * n + 32 * nodes + 64 * (nodes // 2 + 1) + 48 * n + 4 * n
