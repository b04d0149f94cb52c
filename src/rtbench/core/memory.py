"""Host memory checked before a big allocation (issue 14.13: `render --scene plane:200000000`
grew to 24 GB and was killed with no word). Each estimate is an upper bound of the arrays the
code named allocates; what does not fit the memory available now is one line, before anything
is allocated, as the GPU side does (tracers/cuda/memory.py)."""

from __future__ import annotations

import os

from .errors import RtbenchError

# rtbench.core.scenes.shapes.plane: float64 grid and vertices, int64 corner indices and faces, then the
# float32/int32 copies (peak, ~86 bytes a triangle), the scene's triangles (36) and a BVH (below)
PLANE_BYTES_PER_TRIANGLE = 90 + 36
# rtbench.core.bvh.build (binned or thesis): boxes and centroids, the build's node slots, the
# flattened nodes, leaf triangles and temporaries (measured and rounded up in kinds/big_scenes.py)
BVH_BYTES_PER_TRIANGLE = 350
# rtbench.core.scenes.formats.obj.parse: the bytes, the text, its lines and tokens (measured: 14.4 times the
# stanford-bunny's 2.4 MB at the peak), rounded up
OBJ_BYTES_PER_FILE_BYTE = 16


def host_available() -> int | None:
    """Bytes that can be allocated now without swapping (MemAvailable), else physical memory,
    else None where the OS says neither."""
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, ValueError, OSError):
        return None


def check_host(what: str, need: int, detail: str = "") -> None:
    """Refuse ``what`` in one line when ``need`` bytes exceed the host memory available now."""
    have = host_available()
    if have and need > have:
        raise RtbenchError(f"{what}: needs about {need / 2**30:.1f} GiB of host memory{detail}; "
                           f"{have / 2**30:.1f} GiB are available")
