"""Scenes: what every backend renders, a validated float32 triangle soup with an albedo.

    load_scene(spec, models_dir=None)   the one entry: a scene spec (as the CLI and experiment
                                        files write it) to a Scene; scene_kind(spec) checks one
                                        without loading it

The parts, each building on scene.py:

- scene.py     the Scene type and from_arrays, the validation every scene passes;
- loader.py    load_scene and scene_kind: a spec to its part below;
- shapes.py    the thesis's ``plane:N`` and ``sphere``, and the floor of ``spec+floor``;
- families.py  generated scenes of any size: ``grid:MODEL:NxM``, ``soup:N``;
- models.py    the pinned test models: lookup by name, download into the user cache;
- formats/     mesh files (.obj .ply .stl .glb .gltf .off), one module a format, named by suffix
               in formats.READERS (docs/extending.md: adding a format);
- cache.py     validated big files kept as memory-mapped arrays, keyed by the file's SHA-256.
"""

from .loader import SCENE_HELP, load_scene, scene_kind
from .scene import DEFAULT_COLOR, Scene, from_arrays
from .shapes import COLORS, FLOOR_COLOR, FLOOR_SUFFIX, plane, sphere, with_floor

__all__ = ["COLORS", "DEFAULT_COLOR", "FLOOR_COLOR", "FLOOR_SUFFIX", "SCENE_HELP", "Scene", "from_arrays",
           "load_scene", "plane", "scene_kind", "sphere", "with_floor"]
