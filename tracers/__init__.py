"""Backend registry. Backends are imported lazily; a missing dependency or device becomes
'unavailable: why' instead of an ImportError, so `rtbench backends` works everywhere."""

from __future__ import annotations

import importlib

from rtbench.core.errors import RtbenchError

# name -> (module, class). Order: reference first, then CPU, then GPU.
REGISTRY = {
    "embree": ("rtbench.tracers.embree", "EmbreeBackend"),
    "numba": ("rtbench.tracers.numba_cpu", "NumbaBackend"),
    "cuda-thesis": ("rtbench.tracers.cuda.thesis", "ThesisBackend"),
    "cuda": ("rtbench.tracers.cuda.fast", "FastBackend"),
    "warp": ("rtbench.tracers.warp", "WarpBackend"),
    "optix": ("rtbench.tracers.optix", "OptixBackend"),
}

_cache: dict = {}


def names() -> list[str]:
    return list(REGISTRY)


def _load(name: str):
    if name not in REGISTRY:
        raise RtbenchError(f"unknown backend '{name}'; valid: {', '.join(REGISTRY)}")
    if name in _cache:
        return _cache[name]
    mod_name, cls_name = REGISTRY[name]
    try:
        mod = importlib.import_module(mod_name)
        reason = mod.unavailable() if hasattr(mod, "unavailable") else None
        result = (None, reason) if reason else (getattr(mod, cls_name), None)
    except ModuleNotFoundError as e:
        result = (None, f"needs the Python package '{e.name}'")
    except ImportError as e:
        result = (None, f"import failed: {str(e).splitlines()[0]}")
    _cache[name] = result
    return result


def availability(name: str) -> str | None:
    """None when the backend can run here, else why not."""
    return _load(name)[1]


def get(name: str):
    cls, reason = _load(name)
    if cls is None:
        raise RtbenchError(f"backend '{name}' unavailable: {reason}")
    return cls()


def available() -> list[str]:
    return [n for n in REGISTRY if availability(n) is None]
