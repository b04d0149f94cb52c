"""A scene spec, as the CLI and experiment files write it, to a Scene: load_scene, the one entry.

``plane:N``, ``sphere`` (rtbench.core.scenes.shapes), a pinned model (models, read as a mesh
file), ``grid:MODEL:NxM`` and ``soup:N`` (families), a path to a mesh file (formats), any of them
with ``+floor``.
"""

from __future__ import annotations

import os
import re

from ..errors import RtbenchError
from . import families, formats
from .models import MODEL_NAMES, find_model
from .scene import DEFAULT_COLOR, Scene
from .shapes import COLORS, FLOOR_SUFFIX, plane_side, plane, sphere, with_floor

SCENE_HELP = ("plane:N (N = 2*m^2), sphere, " + ", ".join(MODEL_NAMES) + ", grid:MODEL:NxM, soup:N, "
              "or a path to a mesh file (" + " ".join(formats.SUFFIXES) + ") (any + '+floor')")


def scene_kind(spec: str) -> str:
    """What a scene spec names, without loading it: 'plane', 'sphere', 'model' or 'file'; an
    unknown spec or a bad plane size is a one-line error (an experiment file is checked with it
    before anything runs). ``spec+floor`` is the kind of ``spec``."""
    spec = spec.strip()
    if spec.endswith(FLOOR_SUFFIX) and spec != FLOOR_SUFFIX:
        if spec[:-len(FLOOR_SUFFIX)].endswith(FLOOR_SUFFIX):  # two floors in one plane: z-fighting
            raise RtbenchError(f"scene '{spec}': '{FLOOR_SUFFIX}' given twice")
        return scene_kind(spec[:-len(FLOOR_SUFFIX)])
    m = re.fullmatch(r"plane:(\d+)", spec)
    if m:
        plane_side(int(m.group(1)))
        return "plane"
    if spec == "sphere":
        return "sphere"
    if spec in MODEL_NAMES:
        return "model"
    if families.check(spec):  # grid:MODEL:NxM, soup:N (a bad one is its own error)
        return "family"
    if formats.is_mesh_path(spec) or os.sep in spec:
        return "file"
    raise RtbenchError(f"unknown scene '{spec}'; valid: {SCENE_HELP}")


def load_scene(spec: str, models_dir=None) -> Scene:
    """Resolve a scene name (as the CLI and experiment files write it) to a Scene."""
    spec = spec.strip()
    kind = scene_kind(spec)
    if spec.endswith(FLOOR_SUFFIX):
        return with_floor(load_scene(spec[:-len(FLOOR_SUFFIX)], models_dir))
    if kind == "plane":
        return plane(int(spec.split(":", 1)[1]))
    if kind == "sphere":
        return sphere()
    if kind == "family":
        return families.generate(spec, lambda model: load_scene(model, models_dir))
    if kind == "model":
        return formats.load_mesh(find_model(spec, models_dir), name=spec, color=COLORS.get(spec, DEFAULT_COLOR))
    return formats.load_mesh(spec)
