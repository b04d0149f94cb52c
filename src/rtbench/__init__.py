"""rtbench: how much does a GPU speed up ray tracing? The application (runner, results, reports,
CLI) lives here; rtbench.core is what the backends build on, rtbench.tracers the backends,
rtbench.experiments the experiment files (docs/architecture.md)."""

import os as _os

__version__ = "0.1.0"

# numba's on-disk cache (cache=True) goes to the user cache, never into the installed package:
# files left in site-packages/rtbench/__pycache__ outlive a `pip uninstall` and shadow the next
# install as a namespace package. Set before any module of ours imports numba.
if "NUMBA_CACHE_DIR" not in _os.environ:
    _os.environ["NUMBA_CACHE_DIR"] = _os.path.join(
        _os.environ.get("XDG_CACHE_HOME") or _os.path.join(_os.path.expanduser("~"), ".cache"), "rtbench", "numba")
    import sys as _sys

    if "numba.core.config" in _sys.modules:  # numba imported before us read its config already
        _sys.modules["numba.core.config"].CACHE_DIR = _os.environ["NUMBA_CACHE_DIR"]


def __getattr__(name):
    # rtbench.load_run(path): a run folder as pandas frames (rtbench.api; imported on first use,
    # so that `import rtbench` stays light)
    if name in ("load_run", "RunData"):
        from . import api

        return getattr(api, name)
    raise AttributeError(f"module 'rtbench' has no attribute {name!r}")
