"""The live view's wire protocol, shared by the page (view.js), the server and the
scripted client of the `interactive` experiment.

Page -> server, JSON text messages, each at most MAX_MESSAGE bytes, no other keys:

    {"t": "camera", "seq": N, "yaw": deg, "pitch": deg, "zoom": f, "pan": [x, y]}
        the whole orbit state (absolute, so a stale one can be dropped: the newest wins); seq
        grows by at least 1 per message and comes back with the frame that shows it
    {"t": "set", "resolution": "WxH"} | {"t": "set", "backend": NAME} | {"t": "set", "effect": NAME}
        one of the options the server listed in its hello; nothing else (no paths, no scenes)

Server -> page: JSON text {"t": "hello", ...} (the options and the state), {"t": "notice",
"message": ...} (a switch that failed, what the server is doing), and binary frames:

    4 bytes big-endian N | N bytes of JSON header | the encoded image

whose header carries the frame's number, the camera seq it shows, its size and format, and its
times in ms: render (GPU time for GPU backends), download, encode, server (camera message
received -> frame handed to the socket), plus the counters of dropped frames and bad messages.
The page's transfer time is (camera sent -> frame received) - server.
"""

from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass

from ..core.camera import PAN_LIMIT, PITCH_LIMIT_DEG, ZOOM_RANGE

MAX_MESSAGE = 1024  # bytes; a camera message is ~100
MAX_SEQ = 2**53 - 1  # an integer JavaScript holds exactly


class BadMessage(ValueError):
    """A message the server drops (and counts)."""


@dataclass(frozen=True)
class CameraState:
    seq: int = 0
    yaw: float = 0.0
    pitch: float = 0.0
    zoom: float = 1.0
    pan: tuple = (0.0, 0.0)

    def to_message(self) -> dict:
        return {"t": "camera", "seq": self.seq, "yaw": self.yaw, "pitch": self.pitch, "zoom": self.zoom,
                "pan": list(self.pan)}


def _number(v, what) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise BadMessage(f"{what} is not a number")
    try:
        v = float(v)
    except OverflowError:  # an integer of hundreds of digits
        raise BadMessage(f"{what} is out of range") from None
    if not math.isfinite(v):
        raise BadMessage(f"{what} is not finite")
    return v


def _clamp(v, lo, hi):
    return min(max(v, lo), hi)


CAMERA_KEYS = {"t", "seq", "yaw", "pitch", "zoom", "pan"}
SET_KEYS = ("resolution", "backend", "effect")


def parse(raw) -> tuple[str, object]:
    """('camera', CameraState) or ('set', (key, value)); BadMessage for anything else. Values
    are clamped to what the camera accepts; a 'set' value is checked against the lists later."""
    if isinstance(raw, (bytes, bytearray)):
        raise BadMessage("binary message")
    if not isinstance(raw, str):
        raise BadMessage("not a text message")
    if len(raw.encode("utf-8", "surrogatepass")) > MAX_MESSAGE:
        raise BadMessage(f"message over {MAX_MESSAGE} bytes")
    try:
        m = json.loads(raw)
    except (ValueError, RecursionError):
        raise BadMessage("not JSON") from None
    if not isinstance(m, dict):
        raise BadMessage("not a JSON object")
    t = m.get("t")
    if t == "camera":
        if set(m) != CAMERA_KEYS:
            raise BadMessage("camera message keys must be " + ", ".join(sorted(CAMERA_KEYS)))
        seq = m["seq"]
        if isinstance(seq, bool) or not isinstance(seq, int) or not 0 <= seq <= MAX_SEQ:
            raise BadMessage("seq is not a whole number in range")
        pan = m["pan"]
        if not isinstance(pan, list) or len(pan) != 2:
            raise BadMessage("pan is not two numbers")
        yaw = math.remainder(_number(m["yaw"], "yaw"), 360.0)
        pitch = _clamp(_number(m["pitch"], "pitch"), -2 * PITCH_LIMIT_DEG, 2 * PITCH_LIMIT_DEG)
        zoom = _clamp(_number(m["zoom"], "zoom"), *ZOOM_RANGE)
        px, py = (_clamp(_number(v, "pan"), -PAN_LIMIT, PAN_LIMIT) for v in pan)
        return "camera", CameraState(seq, yaw, pitch, zoom, (px, py))
    if t == "set":
        keys = set(m) - {"t"}
        if len(keys) != 1 or not keys <= set(SET_KEYS):
            raise BadMessage("a set message names one of " + ", ".join(SET_KEYS))
        (k,) = keys
        v = m[k]
        if not isinstance(v, str) or len(v) > 64:
            raise BadMessage(f"{k} is not a short string")
        return "set", (k, v)
    raise BadMessage("unknown message type")


def pack_frame(header: dict, image: bytes) -> bytes:
    h = json.dumps(header, separators=(",", ":")).encode()
    return struct.pack(">I", len(h)) + h + image


def unpack_frame(data: bytes) -> tuple[dict, bytes]:
    (n,) = struct.unpack(">I", data[:4])
    return json.loads(data[4:4 + n]), data[4 + n:]


def parse_resolution(s: str) -> tuple[int, int]:
    w, _, h = s.partition("x")
    return int(w), int(h)
