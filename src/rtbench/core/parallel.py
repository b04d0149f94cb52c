"""numba's parallel kernels, safe to call from several Python threads.

numba's `workqueue` threading layer (the one every install has; `omp` and `tbb` need their
runtimes) aborts the process when two threads launch parallel kernels at once, and rtbench does
launch from threads: a frame split across devices renders each device's bands in a thread
(rtbench/multigpu.py), and the host pipeline's shading runs numba kernels. ``serialised`` makes one
kernel launch at a time, process-wide; each launch still uses every core.
"""

from __future__ import annotations

import functools
import threading

_LOCK = threading.Lock()


def serialised(kernel):
    """``kernel`` (a numba ``parallel=True`` dispatcher, called from Python), one launch at a time."""

    @functools.wraps(kernel)
    def call(*args):
        with _LOCK:
            return kernel(*args)

    return call  # functools.wraps keeps the dispatcher as call.__wrapped__
