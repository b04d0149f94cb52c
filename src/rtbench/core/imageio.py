"""Image output, written atomically so that an interrupted run never leaves half an image.

The format follows the file's suffix (.png, .jpg/.jpeg, or any other Pillow writes; no suffix
is PNG): `--out x.jpg` once wrote PNG bytes under a JPEG name. The file gets the mode the umask
allows (mkstemp's 0600 made renders unreadable to others).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

from .errors import RtbenchError

_UMASK = os.umask(0)
os.umask(_UMASK)
LOSSLESS = {"PNG", "TIFF", "BMP", "PPM"}  # formats fine for an image compared byte for byte


def image_format(path) -> str:
    """Pillow's format name for the path's suffix; an unknown suffix is a one-line error."""
    from PIL import Image

    suffix = Path(path).suffix.lower()
    if not suffix:
        return "PNG"
    fmt = Image.registered_extensions().get(suffix)
    if fmt is None or fmt not in Image.SAVE:
        raise RtbenchError(f"{path}: cannot write images as '{suffix}'; use .png (lossless) or .jpg")
    return fmt


def check_out(path) -> Path:
    """Refuse an output path that cannot be written before any work is done: a folder that does
    not exist or is a file, a path that is a folder, an unknown suffix."""
    path = Path(path)
    image_format(path)
    parent = path.parent
    if not parent.exists():
        raise RtbenchError(f"{path}: folder {parent} does not exist")
    if not parent.is_dir():
        raise RtbenchError(f"{path}: {parent} is a file, not a folder")
    if path.is_dir():
        raise RtbenchError(f"{path}: is a folder; name the image file")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise RtbenchError(f"{path}: folder {parent} is not writable")
    return path


def save_png(path, image: np.ndarray) -> Path:
    """Write ``image`` (H, W, 3 uint8) to ``path`` in the format its suffix names (PNG by default)."""
    from PIL import Image

    path = check_out(path)
    fmt = image_format(path)
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as e:
        raise RtbenchError(f"{path}: could not write ({e.strerror})") from None
    os.close(fd)
    try:
        os.chmod(tmp, 0o666 & ~_UMASK)
        Image.fromarray(np.ascontiguousarray(image)).save(tmp, format=fmt)
        os.replace(tmp, path)
    except OSError as e:  # a full disk, a quota
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise RtbenchError(f"{path}: could not write ({e.strerror or e})") from None
    return path
