"""Backend registry: the built-in backends below, then any installed package's entry points in the
group ``rtbench.backends`` (``name = "module:Class"``). Backends are imported lazily, on first
use; a missing dependency, a missing device or a broken plug-in becomes 'unavailable: why'
instead of an exception, so `rtbench backends` works everywhere.

What a backend is (GPU or CPU, its own BVH, its abilities) is declared on its class
(rtbench.tracers.base.Backend); ask ``backend_class(name)`` or ``declared(name, attr)``.
"""

from __future__ import annotations

import importlib

from rtbench.core.errors import RtbenchError

# name -> (module, class). Order: reference first, then CPU, then GPU.
REGISTRY = {
    "embree": ("rtbench.tracers.embree", "EmbreeBackend"),
    "embree-embreex": ("rtbench.tracers.embree", "EmbreexBackend"),  # embree's per-ray path, its check
    "numba": ("rtbench.tracers.numba_cpu", "NumbaBackend"),
    "cuda-thesis": ("rtbench.tracers.cuda.thesis", "ThesisBackend"),
    "cuda": ("rtbench.tracers.cuda.fast", "FastBackend"),
    "warp": ("rtbench.tracers.warp", "WarpBackend"),
    "optix": ("rtbench.tracers.optix", "OptixBackend"),
}
ENTRY_POINT_GROUP = "rtbench.backends"
# The backend every other is checked against, unless a command is told another (--reference).
REFERENCE = "embree"
# checks against this where the reference cannot run (no embreex wheel for the platform)
FALLBACK_REFERENCE = "numba"

_cache: dict = {}  # name -> (class or None, why it cannot be loaded or run here, or None)
_plugins: dict | None = None


def plugins() -> dict:
    """name -> entry point, of the installed packages' backends (a built-in name is not overridden)."""
    global _plugins
    if _plugins is None:
        from importlib.metadata import entry_points  # here: `rtbench --help` needs no package metadata

        found = {}
        try:
            eps = entry_points(group=ENTRY_POINT_GROUP)
        except Exception:  # noqa: BLE001  broken metadata of some other distribution
            eps = ()
        for ep in eps:
            if ep.name not in REGISTRY:
                found.setdefault(ep.name, ep)
        _plugins = found
    return _plugins


def names() -> list[str]:
    return list(REGISTRY) + sorted(plugins())


def _import(name: str):
    if name in REGISTRY:
        mod_name, cls_name = REGISTRY[name]
        return getattr(importlib.import_module(mod_name), cls_name)
    return plugins()[name].load()


def _load(name: str):
    if name in _cache:
        return _cache[name]
    if name not in REGISTRY and name not in plugins():
        raise RtbenchError(f"unknown backend '{name}'; valid: {', '.join(names())}")
    from .base import Backend

    cls, reason = None, None
    try:
        cls = _import(name)
    except ModuleNotFoundError as e:
        reason = f"needs the Python package '{e.name}'"
    except ImportError as e:
        reason = f"import failed: {str(e).splitlines()[0]}"
    except Exception as e:  # noqa: BLE001  a third-party plug-in that fails to import
        reason = f"import failed: {type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}".rstrip(": ")
    if cls is not None and not (isinstance(cls, type) and issubclass(cls, Backend)):
        cls, reason = None, f"'{name}' is not a rtbench.tracers.base.Backend ({cls!r})"
    if cls is not None:
        try:
            reason = cls.unavailable()
        except Exception as e:  # noqa: BLE001  the check itself failed: say so, do not crash
            reason = f"availability check failed: {type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"
    _cache[name] = (cls, reason)
    return _cache[name]


def backend_class(name: str):
    """The class of backend ``name`` (imported, not instantiated): its declared attributes. It may
    still be unavailable here (no GPU); RtbenchError when it cannot even be imported."""
    cls, reason = _load(name)
    if cls is None:
        raise RtbenchError(f"backend '{name}' unavailable: {reason}")
    return cls


def declared(name: str, attr: str, default=None):
    """A declared attribute of backend ``name``, or ``default`` when its class cannot be imported."""
    cls = _load(name)[0]
    return default if cls is None else getattr(cls, attr, default)


def contract(name: str) -> dict:
    """Everything backend ``name`` declares (rtbench.tracers.base.Backend.CONTRACT); {} when its
    class cannot be imported."""
    from .base import Backend

    cls = _load(name)[0]
    if cls is None:
        return {}
    return {k: (list(v) if isinstance(v, tuple) else v) for k in Backend.CONTRACT for v in [getattr(cls, k)]}


def availability(name: str) -> str | None:
    """None when the backend can run here, else why not."""
    return _load(name)[1]


def get(name: str, warm: bool = True):
    """A new backend, warmed where its class declares warm_when_made; ``warm=False`` for one that
    is only asked about (`rtbench backends`), never traced with."""
    cls, reason = _load(name)
    if reason is not None:
        raise RtbenchError(f"backend '{name}' unavailable: {reason}")
    b = cls()
    if warm and cls.warm_when_made:
        b.warm_up()
    return b


def available() -> list[str]:
    return [n for n in names() if availability(n) is None]


def error_modules() -> tuple:
    """The declared error modules of every backend loaded in this process (the CLI's one-line GPU errors)."""
    return tuple(sorted({m for cls, _ in _cache.values() if cls is not None for m in cls.error_modules}))
