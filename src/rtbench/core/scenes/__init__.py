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

# Names resolve on first use: the CLI reads models.MODEL_NAMES and SCENE_HELP while building its
# parser, which must not import numpy (`rtbench --help` stays fast).
_FROM = {"SCENE_HELP": "loader", "load_scene": "loader", "scene_kind": "loader",
         "DEFAULT_COLOR": "scene", "Scene": "scene", "from_arrays": "scene",
         "COLORS": "shapes", "FLOOR_COLOR": "shapes", "FLOOR_SUFFIX": "shapes", "plane": "shapes",
         "sphere": "shapes", "with_floor": "shapes"}
__all__ = sorted(_FROM)


def __getattr__(name):
    if name in _FROM:
        import importlib

        value = getattr(importlib.import_module(f".{_FROM[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
