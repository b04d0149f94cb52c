"""glTF (.gltf, JSON): trimesh's reader, the file checked to be a JSON object first. Given a file
that is not JSON, trimesh's reader reads the folder's ``model.gltf`` instead: a broken file would
render another one."""

from __future__ import annotations

import json
from pathlib import Path

from ...errors import RtbenchError
from . import general


def read(path: Path, fmt: str, label: str, big: bool):
    check_json(path, label)
    return general.read(path, fmt, label)


def check_json(path: Path, label: str) -> None:
    try:
        tree = json.loads(path.read_bytes())
    except (ValueError, UnicodeDecodeError) as e:
        raise RtbenchError(f"{label}: could not be read as GLTF (not JSON: {general.short(e)})") from None
    if not isinstance(tree, dict):
        raise RtbenchError(f"{label}: could not be read as GLTF (its JSON is not an object)")
