"""Experiment kinds, one module each (protocol: rtbench.kinds.base.Kind; how to add one:
docs/extending.md). The registry is this explicit list, in report order; a kind's module is
imported only when the kind is asked for."""

from __future__ import annotations

import importlib

from ..core.errors import RtbenchError

# kind name -> "module:Class" (the module is imported on first use)
REGISTRY = {
    "fps": "rtbench.kinds.thesis:Thesis",  # chapter 5's timed frames and the thesis-shaped tables
    "interactive": "rtbench.kinds.interactive:Interactive",  # Table 5.1 measured through the live view
    "regression": "rtbench.kinds.regression:Regression",
    "refine": "rtbench.kinds.refine:Refine",
    "peers": "rtbench.kinds.peers:Peers",
    "profile": "rtbench.kinds.profile:Profile",
    "big-scenes": "rtbench.kinds.big_scenes:BigScenes",  # issue 18: 10^3 to 10^8 triangles
    "effects": "rtbench.kinds.effects:Effects",  # issue 17: chapter 2's effects, per ray type
}

_loaded: dict = {}


def names() -> list[str]:
    return list(REGISTRY)


def get(name: str):
    """The kind named ``name`` (one instance per process)."""
    if name not in REGISTRY:
        what = "no kind given" if name is None else f"unknown kind '{name}'"
        raise RtbenchError(f"{what}; valid: {', '.join(REGISTRY)}")
    if name not in _loaded:
        mod, cls = REGISTRY[name].split(":")
        _loaded[name] = getattr(importlib.import_module(mod), cls)()
    return _loaded[name]


def every() -> list:
    """Every kind, in registry (report) order."""
    return [get(n) for n in REGISTRY]
