"""Frames to bytes for the page: JPEG or PNG, whichever encodes a frame of the resolution faster.

The choice is measured per resolution on its first frame (Encoder.choose), not assumed, and each
`interactive` cell records every candidate's time (interactive.csv, encode_<name>_ms): on the 2-core
CI machine PNG (zlib level 1) was 5.6x slower or more than the faster JPEG (quality 80) in every
cell of results/cpu-interactive, and simplejpeg (libjpeg-turbo with no PIL image in between) beat
Pillow's JPEG in 18 of its 20 cells, so it is a dependency.
"""

from __future__ import annotations

import io
import threading
import time

import numpy as np

JPEG_QUALITY = 80
TRIES = 5  # per close candidate, when choosing
PRUNE = 3.0


def _time(fn, img) -> float:
    t0 = time.perf_counter()
    fn(img)
    return (time.perf_counter() - t0) * 1e3


def _pixels(image) -> np.ndarray:
    """A C-contiguous (H, W, 3) or (H, W, 4) uint8 host array (the 4th byte is ignored: JPEG
    encoders read RGBX as it is, saving a copy of the frame)."""
    a = np.ascontiguousarray(image, dtype=np.uint8)
    if a.ndim != 3 or a.shape[2] not in (3, 4):
        raise ValueError(f"an image is (H, W, 3|4) uint8, got shape {a.shape}")
    return a


def _pil(img: np.ndarray):
    from PIL import Image

    if img.shape[2] == 4:
        return Image.frombuffer("RGBX", (img.shape[1], img.shape[0]), img, "raw", "RGBX", 0, 1)
    return Image.fromarray(img)


def _jpeg_pillow(img: np.ndarray) -> bytes:
    bio = io.BytesIO()
    _pil(img).save(bio, "JPEG", quality=JPEG_QUALITY)
    return bio.getvalue()


def _png_pillow(img: np.ndarray) -> bytes:
    bio = io.BytesIO()
    im = _pil(img)
    (im.convert("RGB") if im.mode == "RGBX" else im).save(bio, "PNG", compress_level=1)
    return bio.getvalue()


def _jpeg_simplejpeg(img: np.ndarray) -> bytes:
    import simplejpeg

    return simplejpeg.encode_jpeg(img, quality=JPEG_QUALITY, colorspace="RGB" if img.shape[2] == 3 else "RGBX",
                                  colorsubsampling="420", fastdct=True)


def candidates() -> dict:
    """name -> (format, function) of every encoder usable here."""
    out = {}
    try:
        import simplejpeg  # noqa: F401

        out["simplejpeg"] = ("jpeg", _jpeg_simplejpeg)
    except ImportError:
        pass
    out["pillow-jpeg"] = ("jpeg", _jpeg_pillow)
    out["pillow-png"] = ("png", _png_pillow)
    return out


class Encoder:
    """Encodes frames, choosing per resolution the fastest candidate on that resolution's first
    frame (the least of TRIES interleaved times); once chosen, it stays (thread-safe)."""

    def __init__(self, only: str | None = None):
        self.encoders = candidates()
        if only is not None:
            self.encoders = {k: v for k, v in self.encoders.items() if k == only}
        self.chosen: dict = {}  # (w, h) -> name
        self.measured: dict = {}  # (w, h) -> {name: ms}
        self._lock = threading.Lock()

    def choose(self, img: np.ndarray) -> str:
        key = img.shape[1], img.shape[0]
        if key in self.chosen:
            return self.chosen[key]
        with self._lock:
            if key in self.chosen:
                return self.chosen[key]
            # min of interleaved tries (a busy machine slows single tries by 2-3x); a candidate
            # over PRUNE x the best after the first round is not tried again (PNG, 5-10x slower)
            times = {name: _time(fn, img) for name, (_, fn) in self.encoders.items()}
            close = [n for n, t in times.items() if t <= PRUNE * min(times.values())]
            for _ in range(TRIES - 1):
                for n in close:
                    times[n] = min(times[n], _time(self.encoders[n][1], img))
            self.measured[key] = times
            self.chosen[key] = min(times, key=times.get)
        return self.chosen[key]

    def encode(self, image) -> tuple[str, bytes, float]:
        """(format, bytes, encode ms) of a host image."""
        img = _pixels(image)
        name = self.choose(img)
        fmt, fn = self.encoders[name]
        t0 = time.perf_counter()
        data = fn(img)
        return fmt, data, (time.perf_counter() - t0) * 1e3


def to_host(image) -> tuple[np.ndarray, float]:
    """(host array, download ms): a device array (cupy, or anything with .get()) is copied once,
    here, just before it is encoded; a host array is returned as it is (0 ms)."""
    if isinstance(image, np.ndarray):
        return image, 0.0
    t0 = time.perf_counter()
    host = image.get() if hasattr(image, "get") else np.asarray(image)
    return host, (time.perf_counter() - t0) * 1e3
