"""PNG output, written atomically so that an interrupted run never leaves half an image."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

from .errors import RtbenchError


def save_png(path, image: np.ndarray) -> Path:
    from PIL import Image

    path = Path(path)
    if path.parent and not path.parent.exists():
        raise RtbenchError(f"{path}: folder {path.parent} does not exist")
    fd, tmp = tempfile.mkstemp(dir=path.parent or ".", prefix=f".{path.name}.", suffix=".png")
    os.close(fd)
    try:
        Image.fromarray(np.ascontiguousarray(image)).save(tmp, format="PNG")
        os.replace(tmp, path)
    except OSError as e:
        os.unlink(tmp)
        raise RtbenchError(f"{path}: could not write ({e.strerror})") from None
    return path
