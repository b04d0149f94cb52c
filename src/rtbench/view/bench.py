"""Table 5.1 measured: a scripted orbit through the live view's own protocol.

The client (aiohttp, as the page: one WebSocket, JSON camera messages, binary frames) turns the
camera 360 degrees in STEPS steps, keeping at most WINDOW camera messages unanswered (a message
is answered by the first frame showing it or a later one). WINDOW = 1: each step waits for its
frame, so every step gets a frame of its own and its latency is the whole pipeline (render,
download, encode, send, receive), the delay of one move of the mouse; a larger window lets the
server render one step while it encodes the previous (more frames a second, each later). The
page itself sends the newest camera once per animation frame while the user drags, whatever
came back, so a user dragging without pause on a slow backend waits up to one more render.
Per orbit it records:

- delivered FPS: frames received during the orbit / (last frame received - first step sent);
- motion-to-photon latency of each step: its message sent -> the first frame showing it or a
  later step, received (p50, p95);
- per frame, from the frame's header: render (GPU time for GPU backends), download, encode and
  server time (message received -> frame handed to the socket); transfer = latency - server.

"Usable" (Table 5.1's camera column, measured): delivered FPS >= USABLE_FPS and p95 latency
<= USABLE_P95_MS.
"""

from __future__ import annotations

import asyncio
import json
import os
import time

import numpy as np

from ..core.errors import RtbenchError
from . import protocol

STEPS = 120
WINDOW = 1
USABLE_FPS = 10.0
USABLE_P95_MS = 100.0
TIMEOUT_S = 120.0  # no frame for this long: the cell fails


def _load():
    """The 1-minute load average (other work on the machine slows every stage), or None."""
    try:
        return round(os.getloadavg()[0], 2)
    except OSError:
        return None


def _pct(xs, q):
    return float(np.percentile(np.asarray(xs, float), q)) if len(xs) else None


async def _next(ws, timeout):
    from aiohttp import WSMsgType

    msg = await ws.receive(timeout=timeout)
    if msg.type == WSMsgType.TEXT:
        return "text", json.loads(msg.data)
    if msg.type == WSMsgType.BINARY:
        return "frame", protocol.unpack_frame(msg.data)
    raise RtbenchError(f"the live view closed the connection ({msg.type.name}: {msg.data or msg.extra or ''})")


async def _frame_where(ws, pred, timeout):
    """Frames and texts until a frame whose header satisfies pred."""
    end = time.monotonic() + timeout
    while True:
        kind, m = await _next(ws, max(0.01, end - time.monotonic()))
        if kind == "frame" and pred(m[0]):
            return m


async def orbit(url: str, steps: int = STEPS, window: int = WINDOW, warmup: int = 4,
                timeout: float = TIMEOUT_S, start_yaw: float = 0.0) -> dict:
    """One scripted orbit against the live view at ``url`` (http://host:port/)."""
    import aiohttp

    if steps < 1 or window < 1:
        raise RtbenchError("an orbit needs at least one step and a window of at least one message")
    ws_url = url.rstrip("/").replace("http://", "ws://", 1) + "/ws"
    async with aiohttp.ClientSession() as session:
        async with session.ws_connect(ws_url, max_msg_size=0, autoping=True) as ws:
            kind, hello = await _next(ws, timeout)
            if kind != "text" or hello.get("t") != "hello":
                raise RtbenchError("the live view did not say hello")
            seq = hello["state"]["camera"]["seq"]
            await _frame_where(ws, lambda h: True, timeout)  # the frame a new page gets

            async def step(yaw):
                nonlocal seq
                seq += 1
                await ws.send_str(json.dumps(protocol.CameraState(seq, yaw).to_message()))
                return seq, time.perf_counter()

            for i in range(warmup):  # caches, the encoder's choice at this resolution
                s, _ = await step(start_yaw - 2.0 * (warmup - i))
                await _frame_where(ws, lambda h, s=s: h["seq"] >= s, timeout)

            sent = {}  # seq -> send time, of the orbit's steps
            answered = {}  # seq -> latency ms
            frames = []  # (received, header)
            first_seq = seq + 1
            i = 0
            t_first = None
            while len(answered) < steps:
                while i < steps and (seq - max(answered, default=first_seq - 1)) < window:
                    s, t = await step(start_yaw + 360.0 * (i + 1) / steps)
                    sent[s] = t
                    t_first = t if t_first is None else t_first
                    i += 1
                kind, m = await _next(ws, timeout)
                if kind != "frame":
                    continue
                now = time.perf_counter()
                h, _ = m
                if h["seq"] < first_seq:
                    continue  # a warm-up frame still on its way
                frames.append((now, h))
                for s in [s for s in sent if s <= h["seq"] and s not in answered]:
                    answered[s] = (now - sent[s]) * 1e3
            stats = hello, frames, answered, t_first
    hello, frames, answered, t_first = stats
    lat = [answered[s] for s in sorted(answered)]
    elapsed = frames[-1][0] - t_first
    # the first frame showing a step exactly: its latency less the server's part
    shown = {}
    for _, h in frames:
        shown.setdefault(h["seq"], h)
    # never below 0: server_ms is rounded to the microsecond, the page's time is not
    transfer = [max(0.0, answered[s] - h["server_ms"]) for s, h in shown.items() if s in answered]
    col = lambda k: [h[k] for _, h in frames]  # noqa: E731
    fps = len(frames) / elapsed if elapsed > 0 else None
    p95 = _pct(lat, 95)
    last = frames[-1][1]
    return {
        "steps": steps, "window": window, "frames": len(frames), "elapsed_s": elapsed,
        "delivered_fps": fps, "latency_p50_ms": _pct(lat, 50), "latency_p95_ms": p95,
        "latency_max_ms": max(lat) if lat else None,
        "render_ms": _pct(col("render_ms"), 50), "render_p95_ms": _pct(col("render_ms"), 95),
        "download_ms": _pct(col("download_ms"), 50), "encode_ms": _pct(col("encode_ms"), 50),
        "encode_p95_ms": _pct(col("encode_ms"), 95), "server_ms": _pct(col("server_ms"), 50),
        "transfer_ms": _pct(transfer, 50), "transfer_p95_ms": _pct(transfer, 95),
        "frame_bytes": _pct(col("bytes"), 50), "format": last["fmt"], "clock": last["clock"],
        "dropped": last["dropped"],
        "usable": bool(fps is not None and fps >= USABLE_FPS and p95 is not None and p95 <= USABLE_P95_MS),
    }


def measure(renderer, backend: str, width: int, height: int, repeats: int = 1, steps: int = STEPS,
            window: int = WINDOW, warmup: int = 4, encode_threads: int | None = None) -> list[dict]:
    """``repeats`` orbits of a fresh live view of ``renderer``'s scene on 127.0.0.1 (a free
    port), one row each (orbit()'s figures, plus the encoder's measured choice)."""
    from .server import Background, LiveView, ViewServer

    view = LiveView(renderer, width, height, backend, resolutions=(), encode_threads=encode_threads)
    rows = []
    with Background(ViewServer(view, "127.0.0.1", 0)) as srv:
        for r in range(repeats):
            load0 = _load()
            row = asyncio.run(orbit(srv.url, steps, window, warmup, start_yaw=0.0))
            row.update({"repeat": r, "load_start": load0, "load_end": _load()})
            rows.append(row)
    choice = view.encoder.measured.get((width, height), {})
    for row in rows:
        row["encoder"] = view.encoder.chosen.get((width, height))
        row.update({f"encode_{k.replace('-', '_')}_ms": v for k, v in choice.items()})
        row["encode_threads"] = len(view._threads) - 1
        row["bad_messages"] = view.counters.bad_messages
    return rows

