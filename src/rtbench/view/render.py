"""Frames for the live view: one scene, the backends offered, the orbit camera.

The thesis's frame comes from each backend's ``render_view`` (tracers/base.py): the GPU backends
hand back their device image, downloaded once, by the encoder. The other effects (chapter 2's,
rtbench.core.effects where present) are offered as far as the backend can render them, each
with the library's default settings, through rtbench.core.effects.render_frame.
"""

from __future__ import annotations

from ..core.camera import orbit

DEFAULT_EFFECT = "shadows"  # the thesis's frame: Lambert shading and one hard shadow ray


def _effects_lib():
    try:
        from ..core import effects
    except ImportError:  # a tree without chapter 2's effects: the thesis's frame only
        return None
    api = ("EFFECTS", "settings", "unsupported", "render_frame")
    return effects if all(hasattr(effects, n) for n in api) else None


def effects_of(backend) -> list[str]:
    """The effects ``backend`` can render, the thesis's frame first."""
    lib = _effects_lib()
    if lib is None:
        return [DEFAULT_EFFECT]
    return [DEFAULT_EFFECT] + [e for e in lib.EFFECTS if e != DEFAULT_EFFECT
                               and lib.unsupported(backend, lib.settings(e)) is None]


class Renderer:
    """Backends made, warmed up and given the scene on first use; the last that rendered is kept
    as the fallback when a switch fails."""

    def __init__(self, scene, scene_name: str, backends, bvh=None, make=None, instances=None, prepared=None,
                 builder: str = "binned"):
        if make is None:
            from rtbench import tracers

            make = tracers.get
        self.scene, self.scene_name = scene, scene_name
        self.backends = list(backends)
        self._make = make
        self._bvh = bvh
        self._builder = builder
        self._instances = dict(instances or {})
        self._prepared = dict(prepared or {})
        self._owned = set()
        self.last_good = None

    def _bvh_once(self):
        if self._bvh is None:
            from ..core.bvh import build

            self._bvh = build(self.scene, self._builder)
        return self._bvh

    def get(self, name: str, notice=None):
        if name not in self._prepared:
            if name not in self._instances:
                if notice:
                    notice(f"starting {name}")
                b = self._make(name)
                self._owned.add(name)
                b.warm_up()
                self._instances[name] = b
            b = self._instances[name]
            if notice:
                notice(f"preparing {self.scene_name} for {name}")
            self._prepared[name] = b.prepare(self.scene, bvh=None if b.own_bvh else self._bvh_once())
        return self._instances[name], self._prepared[name]

    def effects(self, name: str) -> list[str]:
        b = self._instances.get(name)
        if b is None:
            b, _ = self.get(name)
        return effects_of(b)

    def camera(self, cam, width: int, height: int):
        return orbit(self.scene, width, height, cam.yaw, cam.pitch, cam.zoom, cam.pan)

    def render(self, name: str, effect: str, cam, width: int, height: int, notice=None):
        """(image, frame ms, 'gpu' | 'wall'): the image may be a device array."""
        b, prep = self.get(name, notice)
        camera = self.camera(cam, width, height)
        if effect == DEFAULT_EFFECT:
            image, ms = b.render_view(prep, camera, width, height)
        else:
            lib = _effects_lib()
            out = lib.render_frame(b, prep, camera, width, height, lib.settings(effect))
            image, ms = out["image"], out["frame_ms"]
        self.last_good = name
        return image, float(ms), "gpu" if b.kind == "gpu" else "wall"

    def close(self):
        for n in self._owned:
            self._instances[n].close()
        self._owned.clear()
        self._prepared.clear()
