"""Frames to bytes for the page: JPEG or PNG, whichever encodes a frame of the resolution faster.

Measured on the 2-core CI machine, the cow (ms; sizes in KB): JPEG q80 is 5-10x faster than PNG
at every size (640x480: Pillow JPEG 1.7, PNG level 1 9.9; 1920x1080: 14.2 against 68.6), and
simplejpeg (libjpeg-turbo, no PIL image in between) halves Pillow's JPEG time at 1920x1080
(7.1 ms), so it is used when installed. The choice is still measured per resolution on the
first frame (Encoder.choose), not assumed, so a machine where it differs picks for itself.
"""

from __future__ import annotations

import io
import threading
import time

import numpy as np

JPEG_QUALITY = 80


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
    frame (each encodes it twice, the faster time counts); once chosen, it stays (thread-safe)."""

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
            times = {}
            for name, (_, fn) in self.encoders.items():
                best = float("inf")
                for _ in range(2):
                    t0 = time.perf_counter()
                    fn(img)
                    best = min(best, (time.perf_counter() - t0) * 1e3)
                times[name] = best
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
