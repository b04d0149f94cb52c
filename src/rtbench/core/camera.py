"""The camera of Listing 4.1, framing on a scene's bounds, and the one ray generator.

Listing 4.1 makes a ray from parameters computed once on the CPU:

    alpha = x / width;  beta = y / height
    direction = camera.direction + camera.xDirection * alpha * camera.xScale
                                 + camera.yDirection * beta  * camera.yScale

We sample pixel centres (x + 0.5) and normalise the direction so that every backend reports t
as a distance. The arithmetic is float32 in a fixed order, written so that the CUDA kernels
(with non-fused intrinsics) produce bit-identical rays: every backend traces exactly these rays.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numba as nb
import numpy as np

from .errors import RtbenchError
from .parallel import serialised

F32 = np.float32

# Direction from the scene centre towards the eye, and towards the light (from above).
VIEW_FROM = (0.30, 0.55, 1.0)
LIGHT_FROM = (0.25, 3.0, 0.6)
FOV_Y_DEG = 40.0
BACKGROUND = (0.08, 0.08, 0.12)
AMBIENT = 0.12
MAX_PIXELS = 16384 * 16384


def check_resolution(width, height) -> tuple[int, int]:
    for what, v in (("width", width), ("height", height)):
        try:
            int(v)
        except (TypeError, ValueError):
            raise RtbenchError(f"resolution: {what} must be a whole number, got '{v}'") from None
    w, h = int(width), int(height)
    if w <= 0 or h <= 0:
        raise RtbenchError(f"resolution must be positive, got {w}x{h}")
    if w * h > MAX_PIXELS:
        raise RtbenchError(f"resolution {w}x{h} is larger than rtbench supports ({MAX_PIXELS} pixels)")
    need, have = w * h * HOST_BYTES_PER_PIXEL, host_memory()
    if have and need > have:
        raise RtbenchError(f"resolution {w}x{h} needs about {need / 2**30:.1f} GiB of host memory for its "
                           f"ray and image buffers; this machine has {have / 2**30:.1f} GiB")
    return w, h


# Peak host bytes per pixel of a frame (rays, hits, shadow rays, image; the numpy path of
# rtbench.core.shading is the largest): refuse up front rather than die half-way, or be OOM-killed.
HOST_BYTES_PER_PIXEL = 256


def host_memory() -> int:
    """Physical memory in bytes, or 0 where the OS does not say."""
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, ValueError, OSError):
        return 0


@dataclass(frozen=True)
class Camera:
    """Listing 4.1's parameters, all float32: position, the direction to the image's top-left
    corner, the unit x/y image axes and their scales (image-plane width/height at distance 1)."""

    position: tuple
    direction: tuple
    x_direction: tuple
    y_direction: tuple
    x_scale: float
    y_scale: float
    light: tuple

    def params(self) -> np.ndarray:
        """20 float32, the GPU's copy: pos, corner dir, xdir, ydir (3 each), xscale, yscale,
        light (3), 3 pad. Mirrored by ``struct CameraParams`` in the .cu files."""
        return np.array(
            [*self.position, *self.direction, *self.x_direction, *self.y_direction,
             self.x_scale, self.y_scale, *self.light, 0.0, 0.0, 0.0], F32)

    def rays(self, width: int, height: int):
        """Origins (N,3) and unit directions (N,3), float32, row-major from the top-left pixel:
        rays_numpy's arithmetic in a parallel kernel, bit for bit (tests/test_camera.py)."""
        width, height = check_resolution(width, height)
        o = np.empty((width * height, 3), F32)
        d = np.empty((width * height, 3), F32)
        _rays(np.array(self.position, F32), np.array(self.direction, F32), np.array(self.x_direction, F32),
              np.array(self.y_direction, F32), F32(self.x_scale), F32(self.y_scale), width, height, o, d)
        return o, d

    def rays_numpy(self, width: int, height: int):
        """The definition of the rays, in numpy (the kernels mirror it; rays() runs it fast)."""
        width, height = check_resolution(width, height)
        x = np.arange(width, dtype=F32)
        y = np.arange(height, dtype=F32)
        alpha = (x + F32(0.5)) / F32(width)
        beta = (y + F32(0.5)) / F32(height)
        sx = alpha * F32(self.x_scale)  # (W,)
        sy = beta * F32(self.y_scale)  # (H,)
        c = np.array(self.direction, F32)
        xd = np.array(self.x_direction, F32)
        yd = np.array(self.y_direction, F32)
        # ((c + xd*sx) + yd*sy), component-wise, in float32: mirrored exactly by the CUDA kernels.
        d = (c[None, None, :] + xd[None, None, :] * sx[None, :, None]) + yd[None, None, :] * sy[:, None, None]
        d = d.reshape(-1, 3)
        n = np.sqrt((d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]) + d[:, 2] * d[:, 2])
        d = d / n[:, None]
        o = np.empty_like(d)
        o[:] = np.array(self.position, F32)
        return o, np.ascontiguousarray(d, dtype=F32)


@nb.njit(inline="always", cache=True)
def pixel_offset(i, size, scale):
    """Pixel i's offset along an image axis of ``size`` pixels (float32) and ``scale``: sx or sy."""
    return ((np.float32(i) + np.float32(0.5)) / size) * scale


@nb.njit(inline="always", cache=True)
def pixel_dir(c, xd, yd, sx, sy):
    """The unit direction at offsets (sx, sy) (pixel_offset), rays_numpy's arithmetic: the one
    scalar form, for _rays and the kernels that make their rays in place."""
    dx = (c[0] + xd[0] * sx) + yd[0] * sy
    dy = (c[1] + xd[1] * sx) + yd[1] * sy
    dz = (c[2] + xd[2] * sx) + yd[2] * sy
    n = np.sqrt((dx * dx + dy * dy) + dz * dz)
    return dx / n, dy / n, dz / n


@serialised
@nb.njit(parallel=True, cache=True)
def _rays(pos, c, xd, yd, x_scale, y_scale, width, height, o, d):
    fw, fh = np.float32(width), np.float32(height)
    for y in nb.prange(height):
        sy = pixel_offset(y, fh, y_scale)
        for x in range(width):
            i = y * width + x
            d[i, 0], d[i, 1], d[i, 2] = pixel_dir(c, xd, yd, pixel_offset(x, fw, x_scale), sy)
            o[i, 0], o[i, 1], o[i, 2] = pos[0], pos[1], pos[2]


def _unit(v):
    v = np.asarray(v, np.float64)
    return v / np.linalg.norm(v)


def frame(scene, width: int, height: int, fov_y_deg: float = FOV_Y_DEG) -> Camera:
    """A camera looking at the scene's bounding sphere from the front, above; light above it."""
    return orbit(scene, width, height, fov_y_deg=fov_y_deg)


# The live view's orbit limits (rtbench.view clamps what the page sends to these).
PITCH_LIMIT_DEG = 89.0
ZOOM_RANGE = (0.05, 20.0)
PAN_LIMIT = 10.0  # in scene radii


def orbit(scene, width: int, height: int, yaw: float = 0.0, pitch: float = 0.0, zoom: float = 1.0,
          pan=(0.0, 0.0), fov_y_deg: float = FOV_Y_DEG) -> Camera:
    """frame()'s camera moved about the scene: ``yaw`` degrees around the vertical axis, ``pitch``
    degrees up (the elevation kept within +-PITCH_LIMIT_DEG), the distance times ``zoom``, the
    point looked at moved by ``pan`` (right, up) in scene radii. The light stays where frame()
    puts it, so the shading changes as the camera moves. All zero (zoom 1) is frame() exactly."""
    width, height = check_resolution(width, height)
    lo, hi = (b.astype(np.float64) for b in scene.bounds)
    center = 0.5 * (lo + hi)
    radius = max(0.5 * float(np.linalg.norm(hi - lo)), 1e-30)
    half_h = math.tan(math.radians(fov_y_deg) / 2)
    half_w = half_h * width / height
    fit = min(half_h, half_w)
    dist = radius * math.sqrt(1 + fit * fit) / fit * 1.02
    view = _unit(VIEW_FROM)
    if yaw or pitch:
        elev = math.asin(view[1])
        azim = math.atan2(view[0], view[2]) + math.radians(yaw)
        lim = math.radians(PITCH_LIMIT_DEG)
        elev = min(max(elev + math.radians(pitch), -lim), lim)
        view = np.array([math.cos(elev) * math.sin(azim), math.sin(elev), math.cos(elev) * math.cos(azim)])
    if zoom != 1.0:
        dist *= min(max(float(zoom), ZOOM_RANGE[0]), ZOOM_RANGE[1])
    fwd = -view
    right = _unit(np.cross(fwd, (0.0, 1.0, 0.0)))
    up = np.cross(right, fwd)
    px, py = (min(max(float(v), -PAN_LIMIT), PAN_LIMIT) for v in pan)
    target = center + (right * px + up * py) * radius if (px or py) else center
    pos = target - fwd * dist
    corner = fwd - right * half_w + up * half_h
    light = center + radius * np.asarray(LIGHT_FROM)
    t = lambda v: tuple(float(F32(c)) for c in v)  # noqa: E731
    return Camera(t(pos), t(corner), t(right), t(-up), float(F32(2 * half_w)), float(F32(2 * half_h)), t(light))
