"""The live view's server: one scene, one page, frames over one WebSocket.

aiohttp: one well-kept dependency gives the HTTP server for the page and the WebSocket on the
same port, with asyncio backpressure on sends (what the newest-frame rule needs), and its
client drives the `interactive` experiment through the very protocol the page uses.

Three stages, each handing the next only its newest item (a Slot, never a queue that grows):

    camera messages -> [render thread] -> Slot -> [encode threads] -> newest packet -> [sender]

The render thread renders the latest state whenever it changed (GPU backends leave the image on
the GPU: rtbench.view.render); encode threads download it once and encode it (rtbench.view.encode);
the sender coroutine hands the socket the newest encoded frame when the previous send is done,
so a slow page gets fewer, fresher frames (counted as dropped) and the latency stays bounded.
"""

from __future__ import annotations

import asyncio
import errno
import ipaddress
import json
import logging
import os
import re
import socket
import sys
import threading
import time
from dataclasses import dataclass, field
from importlib import resources

from ..core.errors import RtbenchError
from . import protocol
from .encode import Encoder, to_host
from .protocol import BadMessage, CameraState

RESOLUTIONS = ("320x240", "640x480", "1024x768", "1280x720", "1920x1080")
TRANSPORT_MAX = 64 * 1024  # aiohttp closes a connection that sends a message larger than this
LOCAL_HOSTS = ("127.0.0.1", "localhost", "::1")
ANY_ADDRESS = ("0.0.0.0", "::")
# every response: no other site may frame the page (clickjacking the camera's controls)
NO_FRAMING = {"X-Frame-Options": "DENY", "Content-Security-Policy": "frame-ancestors 'none'",
              "X-Content-Type-Options": "nosniff"}
PAGE_CSP = ("default-src 'self'; img-src 'self' blob:; connect-src 'self'; style-src 'self' 'unsafe-inline'; "
            "frame-ancestors 'none'")
_HOSTNAME = re.compile(r"(?=.{1,253}$)([a-z0-9_]([a-z0-9_-]{0,61}[a-z0-9_])?)(\.[a-z0-9_]([a-z0-9_-]{0,61}[a-z0-9_])?)*")


def host_name(name: str) -> str:
    """A name or address for --allow-host, as the Host check compares it (lower case, no final dot)."""
    n = str(name).strip().lower().rstrip(".")
    try:
        return str(ipaddress.ip_address(n.strip("[]")))
    except ValueError:
        pass
    if not _HOSTNAME.fullmatch(n) or n.startswith("-"):
        raise RtbenchError(f"--allow-host: '{name}' is not a host name or address (no port, no path)")
    return n


def _split_host(value: str) -> tuple[str, int | None] | None:
    """A Host header as (name, port or None), the name as host_name() writes it; None if malformed."""
    m = re.fullmatch(r"(\[[0-9a-fA-F:.]+\]|[^:\[\]]+)(?::([0-9]{1,5}))?", value or "")
    if not m:
        return None
    try:
        return host_name(m.group(1)), int(m.group(2)) if m.group(2) else None
    except RtbenchError:
        return None


def own_names() -> set:
    """This machine's names and the addresses they resolve to (a page reached from the network)."""
    names = set()
    for n in {socket.gethostname(), socket.getfqdn()}:
        try:
            names.add(host_name(n))
            names |= {str(ipaddress.ip_address(i[4][0].split("%")[0])) for i in socket.getaddrinfo(n, None)}
        except (RtbenchError, OSError, ValueError):
            pass
    return names


class OneLineLog(logging.Handler):
    """aiohttp's log of a request it refused (a 20 KB header, bad HTTP) as at most one line per
    ``every`` seconds on stderr, never a traceback; the lines left out are counted in the next."""

    def __init__(self, every: float = 10.0):
        super().__init__(logging.ERROR)
        self.every = every
        self._last = None
        self.left_out = 0

    def emit(self, record):
        now = time.monotonic()
        if self._last is not None and now - self._last < self.every:
            self.left_out += 1
            return
        self._last = now
        e = record.exc_info[1] if record.exc_info else None
        why = (f"{getattr(e, 'code', '')} {getattr(e, 'message', None) or e}".strip() if e is not None
               else record.getMessage())
        why = " ".join(str(why).split())[:160]
        more = f" ({self.left_out} more refused since the last line)" if self.left_out else ""
        self.left_out = 0
        try:
            print(f"rtbench view: refused a request: {why}{more}", file=sys.stderr, flush=True)
        except (OSError, ValueError):
            pass


def http_logger() -> logging.Logger:
    """A logger of one server's own (not in logging's tree: nothing propagates to the root's)."""
    log = logging.Logger("rtbench.view.http")
    log.addHandler(OneLineLog())
    return log


class Slot:
    """A one-item mailbox: put() replaces what was not taken yet (and says so); get() waits."""

    def __init__(self):
        self._item = None
        self._cv = threading.Condition()
        self.replaced = 0
        self.closed = False

    def put(self, item) -> bool:
        with self._cv:
            was = self._item is not None
            if was:
                self.replaced += 1
            self._item = item
            self._cv.notify()
            return was

    def get(self, timeout=None):
        with self._cv:
            end = None if timeout is None else time.monotonic() + timeout
            while self._item is None and not self.closed:
                left = None if end is None else end - time.monotonic()
                if left is not None and left <= 0:
                    return None
                self._cv.wait(left)
            item, self._item = self._item, None
            return item

    def close(self):
        with self._cv:
            self.closed = True
            self._cv.notify_all()


@dataclass
class State:
    """What the page has asked for; ``version`` grows with every change."""

    camera: CameraState = CameraState()
    received: float = 0.0  # perf_counter when the camera message arrived
    width: int = 640
    height: int = 480
    backend: str = ""
    effect: str = "shadows"
    version: int = 0


@dataclass
class Counters:
    rendered: int = 0
    encoded: int = 0
    sent: int = 0
    dropped_render: int = 0  # rendered frames replaced before an encoder took them
    dropped_send: int = 0  # encoded frames replaced before the socket was free
    stale_encode: int = 0  # frames an encoder finished after a newer one had been sent
    bad_messages: int = 0
    rejected: int = 0  # well-formed 'set' messages naming no listed option
    stale_camera: int = 0  # camera messages with a seq not above the last one
    render_errors: int = 0
    bad_reasons: dict = field(default_factory=dict)

    def bad(self, why: str):
        self.bad_messages += 1
        self.bad_reasons[why] = self.bad_reasons.get(why, 0) + 1


class LiveView:
    """The stages without the network: set_camera/choose from any thread, on_packet(dict)
    called (from an encode thread) with each encoded frame, newest first wins downstream."""

    def __init__(self, renderer, width: int, height: int, backend: str, resolutions=RESOLUTIONS,
                 encoder: Encoder | None = None, encode_threads: int | None = None):
        self.renderer = renderer
        self.encoder = encoder or Encoder()
        res = list(dict.fromkeys([*resolutions, f"{width}x{height}"]))
        self.options = {"resolutions": sorted(res, key=lambda r: protocol.parse_resolution(r)[0]
                                              * protocol.parse_resolution(r)[1]),
                        "backends": list(renderer.backends), "effects": renderer.effects(backend)}
        self.state = State(width=width, height=height, backend=backend, version=1,
                           effect=self.options["effects"][0], received=time.perf_counter())
        self.counters = Counters()
        self._cv = threading.Condition()
        self._rendered = Slot()
        self._stop = threading.Event()
        self._frame_no = 0
        self.on_packet = None
        self.on_notice = None
        self.on_hello = None  # the options changed (another backend's effects)
        self._shown_backend = backend
        n = encode_threads or max(1, min(4, (os.cpu_count() or 2) // 2))
        self._threads = [threading.Thread(target=self._render_loop, name="rtbench-view-render", daemon=True)]
        self._threads += [threading.Thread(target=self._encode_loop, name=f"rtbench-view-encode-{i}", daemon=True)
                          for i in range(n)]

    # ------------------------------------------------------------ input
    def set_camera(self, cam: CameraState, received: float | None = None) -> bool:
        with self._cv:
            if cam.seq <= self.state.camera.seq:  # pages number from the hello's seq + 1
                self.counters.stale_camera += 1
                return False
            self.state.camera, self.state.received = cam, received or time.perf_counter()
            self.state.version += 1
            self._cv.notify_all()
        return True

    def choose(self, key: str, value: str) -> bool:
        """A 'set' message: only values of the listed options are taken."""
        listed = {"resolution": self.options["resolutions"], "backend": self.options["backends"],
                  "effect": self.options["effects"]}[key]
        if value not in listed:
            self.counters.rejected += 1
            return False
        with self._cv:
            if key == "resolution":
                self.state.width, self.state.height = protocol.parse_resolution(value)
            elif key == "backend":
                self.state.backend = value
            else:
                self.state.effect = value
            self.state.received = time.perf_counter()
            self.state.version += 1
            self._cv.notify_all()
        return True

    def hello(self) -> dict:
        s = self.state
        return {"t": "hello", "scene": self.renderer.scene_name, "options": self.options,
                "state": {"resolution": f"{s.width}x{s.height}", "backend": s.backend, "effect": s.effect,
                          "camera": s.camera.to_message()},
                "limits": {"max_message": protocol.MAX_MESSAGE}}

    # ------------------------------------------------------------ stages
    def start(self):
        for t in self._threads:
            t.start()

    def stop(self, timeout: float = 10.0):
        self._stop.set()
        with self._cv:
            self._cv.notify_all()
        self._rendered.close()
        for t in self._threads:
            if t.is_alive():
                t.join(timeout)

    def _notice(self, msg: str):
        if self.on_notice:
            self.on_notice(msg)

    def _render_loop(self):
        done = self.state.version  # nothing is rendered before a page asks (connecting bumps it)
        while not self._stop.is_set():
            with self._cv:
                while self.state.version == done and not self._stop.is_set():
                    self._cv.wait(0.5)
                if self._stop.is_set():
                    return
                s = State(**self.state.__dict__)
            done = s.version
            try:
                image, ms, clock = self.renderer.render(s.backend, s.effect, s.camera, s.width, s.height,
                                                        notice=self._notice)
            except Exception as e:  # noqa: BLE001  a backend that fails must not end the view
                self.counters.render_errors += 1
                why = str(e).splitlines()[0][:200] if str(e) else type(e).__name__
                fallback = self.renderer.last_good
                self._notice(f"{s.backend} failed: {why}" + (f"; back to {fallback}" if fallback else ""))
                with self._cv:
                    if fallback and fallback != s.backend and self.state.backend == s.backend:
                        self.state.backend = fallback
                        self.state.version += 1
                continue
            if s.backend != self._shown_backend:
                self._shown_backend = s.backend
                effects = self.renderer.effects(s.backend)
                if effects != self.options["effects"]:
                    self.options["effects"] = effects
                    with self._cv:
                        if self.state.effect not in effects:
                            self.state.effect = effects[0]
                    if self.on_hello:
                        self.on_hello(self.hello())
            self._frame_no += 1
            self.counters.rendered += 1
            if self._rendered.put({"n": self._frame_no, "state": s, "image": image, "render_ms": ms,
                                   "clock": clock}):
                self.counters.dropped_render += 1

    def _encode_loop(self):
        while not self._stop.is_set():
            item = self._rendered.get(timeout=0.5)
            if item is None:
                continue
            try:
                host, dl_ms = to_host(item["image"])
                fmt, data, enc_ms = self.encoder.encode(host)
            except Exception as e:  # noqa: BLE001
                self.counters.render_errors += 1
                self._notice(f"encoding failed: {type(e).__name__}")
                continue
            self.counters.encoded += 1
            s = item["state"]
            header = {"n": item["n"], "seq": s.camera.seq, "w": s.width, "h": s.height, "fmt": fmt,
                      "backend": s.backend, "effect": s.effect, "clock": item["clock"],
                      "render_ms": round(item["render_ms"], 3), "download_ms": round(dl_ms, 3),
                      "encode_ms": round(enc_ms, 3), "bytes": len(data)}
            if self.on_packet:
                self.on_packet({"header": header, "data": data, "received": s.received})

    def stats(self) -> dict:
        c = self.counters
        return {k: v for k, v in c.__dict__.items()}


class Sender:
    """The newest-frame rule at the socket: offer() keeps only the newest packet; run() sends
    it when the previous send has finished (aiohttp's send waits while the socket is full)."""

    def __init__(self, send, counters: Counters):
        self._send = send  # async (bytes) -> None
        self.counters = counters
        self._latest = None
        self._event = asyncio.Event()
        self._last_n = 0

    def offer(self, packet: dict):
        """On the event loop: replace the waiting packet (counted as dropped) with a newer one."""
        if packet["header"]["n"] <= self._last_n or (self._latest and packet["header"]["n"] <= self._latest["header"]["n"]):
            self.counters.stale_encode += 1
            return
        if self._latest is not None:
            self.counters.dropped_send += 1
        self._latest = packet
        self._event.set()

    async def run(self):
        while True:
            await self._event.wait()
            self._event.clear()
            p, self._latest = self._latest, None
            if p is None:
                continue
            h = dict(p["header"])
            h["server_ms"] = round((time.perf_counter() - p["received"]) * 1e3, 3)
            h["dropped"] = self.counters.dropped_render + self.counters.dropped_send
            h["bad"] = self.counters.bad_messages
            self._last_n = h["n"]
            await self._send(protocol.pack_frame(h, p["data"]))
            self.counters.sent += 1


class ViewServer:
    """The page, its script and /ws on host:port; one page connected at a time."""

    def __init__(self, view: LiveView, host: str = "127.0.0.1", port: int = 8765,
                 exit_when_closed: float | None = None, allow_hosts=()):
        self.view = view
        self.host, self.port = host, port
        self.allow_hosts = {host_name(n) for n in allow_hosts}  # --allow-host: names a page may use
        self._names = None
        self.exit_when_closed = exit_when_closed
        self.loop = None
        self.runner = None
        self.stopped = None
        self._sender = None
        self._ws = None
        self._closed_at = None

    # ------------------------------------------------------------ http
    def _allowed_names(self, request) -> set:
        if self._names is None:
            names = {host_name(n) for n in LOCAL_HOSTS} | self.allow_hosts
            if self.host in ANY_ADDRESS:
                names |= own_names()
            else:
                names.add(host_name(self.host))
            self._names = names
        names = set(self._names)
        sock = request.transport.get_extra_info("sockname") if request.transport else None
        if sock:  # the address this request reached: the machine's own, whatever the interface
            try:
                names.add(str(ipaddress.ip_address(str(sock[0]).split("%")[0])))
            except ValueError:
                pass
        return names

    def _check_request(self, request) -> str | None:
        """Why a request is refused (DNS rebinding: a Host not on the allow-list, in every mode;
        another site's page: a foreign Origin), or None. A client that sends no Origin (not a
        browser) is allowed."""
        host = _split_host(request.headers.get("Host", ""))
        if host is None or host[0] not in self._allowed_names(request) or host[1] not in (None, self.port):
            return "foreign host"
        origin = request.headers.get("Origin")
        if origin is not None and origin != f"http://{request.host}":
            return "foreign origin"
        return None

    @staticmethod
    async def _headers(request, response):
        for k, v in NO_FRAMING.items():
            response.headers.setdefault(k, v)

    async def _static(self, request):
        from aiohttp import web

        if why := self._check_request(request):
            return web.Response(status=403, text=why)
        name = {"/": "index.html", "/view.js": "view.js"}[request.path]
        body = resources.files("rtbench.view").joinpath(name).read_bytes()
        ctype = "text/html" if name.endswith(".html") else "text/javascript"
        return web.Response(body=body, content_type=ctype, charset="utf-8",
                            headers={"Cache-Control": "no-store", "Content-Security-Policy": PAGE_CSP})

    async def _ws_handler(self, request):
        from aiohttp import WSMsgType, web

        if why := self._check_request(request):
            return web.Response(status=403, text=why)
        if self._ws is not None and not self._ws.closed:
            return web.Response(status=409, text="another page is connected")
        ws = web.WebSocketResponse(max_msg_size=TRANSPORT_MAX, heartbeat=None)
        await ws.prepare(request)
        self._ws, self._closed_at = ws, None
        counters = self.view.counters
        task = None
        try:  # whatever happens from here on, the page's slot is given back (finally)
            sender = Sender(ws.send_bytes, counters)
            self._sender = sender
            task = asyncio.ensure_future(sender.run())
            await ws.send_str(json.dumps(self.view.hello()))
            with self.view._cv:  # a fresh page gets a frame of the present state at once
                self.view.state.received = time.perf_counter()
                self.view.state.version += 1
                self.view._cv.notify_all()
            async for msg in ws:
                if msg.type == WSMsgType.TEXT:
                    if why := self._on_text(msg.data):
                        await ws.send_str(json.dumps({"t": "notice", "message": f"message refused: {why}"}))
                elif msg.type == WSMsgType.BINARY:
                    counters.bad("binary message")
                    await ws.send_str(json.dumps({"t": "notice", "message": "message refused: binary message"}))
                elif msg.type == WSMsgType.ERROR:
                    counters.bad("transport error")
                    break
        except ConnectionError:
            pass  # the page went away mid-send
        except Exception as e:  # noqa: BLE001  a fault here must not end the server or keep the slot
            counters.bad(f"server error: {type(e).__name__}")
        finally:
            if task is not None:
                task.cancel()
            self._sender = None
            if ws.close_code == 1009:  # aiohttp's answer to a message over TRANSPORT_MAX
                counters.bad(f"message over {TRANSPORT_MAX} bytes")
            if not ws.closed:
                try:
                    await ws.close()
                except Exception:  # noqa: BLE001  a transport already gone
                    pass
            if self._ws is ws:
                self._ws = None
            self._closed_at = time.monotonic()
        return ws

    def _on_text(self, raw: str) -> str | None:
        """Hand a text message on; the one line why it was refused, or None."""
        now = time.perf_counter()
        try:
            what, value = protocol.parse(raw)
        except BadMessage as e:
            self.view.counters.bad(str(e))
            return str(e)
        except Exception as e:  # noqa: BLE001  the parser's own fault: refused, never raised
            self.view.counters.bad(type(e).__name__)
            return type(e).__name__
        try:
            if what == "camera":
                self.view.set_camera(value, now)
            else:
                self.view.choose(*value)
        except Exception as e:  # noqa: BLE001
            self.view.counters.bad(type(e).__name__)
            return type(e).__name__
        return None

    # ------------------------------------------------------------ frames and notices from threads
    def _packet(self, p):
        if self.loop is not None and not self.loop.is_closed():
            self.loop.call_soon_threadsafe(self._deliver, p)

    def _deliver(self, p):
        if self._sender is not None:
            self._sender.offer(p)

    def _notice(self, msg: str):
        self._text({"t": "notice", "message": msg})

    def _text(self, obj: dict):
        def send():
            if self._ws is not None and not self._ws.closed:
                asyncio.ensure_future(self._ws.send_str(json.dumps(obj)))

        if self.loop is not None and not self.loop.is_closed():
            self.loop.call_soon_threadsafe(send)

    # ------------------------------------------------------------ life
    async def start(self):
        from aiohttp import web

        self.loop = asyncio.get_running_loop()
        self.stopped = asyncio.Event()
        app = web.Application(client_max_size=4096)
        app.on_response_prepare.append(self._headers)
        app.router.add_get("/", self._static)
        app.router.add_get("/view.js", self._static)
        app.router.add_get("/ws", self._ws_handler)
        self.runner = web.AppRunner(app, access_log=None, handle_signals=False, logger=http_logger())
        await self.runner.setup()
        site = web.TCPSite(self.runner, self.host, self.port, reuse_address=False)
        try:
            await site.start()
        except OSError as e:
            await self.runner.cleanup()
            if e.errno == errno.EADDRINUSE:
                raise RtbenchError(f"port {self.port} on {self.host} is in use; choose another with --port") from None
            if e.errno in (errno.EADDRNOTAVAIL, errno.EAFNOSUPPORT) or isinstance(e, socket.gaierror):
                raise RtbenchError(f"cannot listen on {self.host}: not an address of this machine") from None
            raise RtbenchError(f"cannot listen on {self.host}:{self.port}: {e.strerror or e}") from None
        if self.port == 0:
            self.port = site._server.sockets[0].getsockname()[1]
        self.view.on_packet = self._packet
        self.view.on_notice = self._notice
        self.view.on_hello = self._text
        self.view.start()

    @staticmethod
    def check_port(host: str, port: int) -> None:
        """Refuse a port in use before the (slow) scene preparation; start() still checks."""
        if port == 0:
            return
        try:
            infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
        except socket.gaierror:
            raise RtbenchError(f"cannot listen on {host}: not an address of this machine") from None
        fam, _, _, _, addr = infos[0]
        with socket.socket(fam, socket.SOCK_STREAM) as s:
            try:
                s.bind(addr)
            except OSError as e:
                if e.errno == errno.EADDRINUSE:
                    raise RtbenchError(f"port {port} on {host} is in use; choose another with --port") from None
                raise RtbenchError(f"cannot listen on {host}:{port}: {e.strerror or e}") from None

    @property
    def url(self) -> str:
        h = f"[{self.host}]" if ":" in self.host else self.host
        h = "127.0.0.1" if self.host in ("0.0.0.0", "::") else h
        return f"http://{h}:{self.port}/"

    async def serve(self):
        """Until stop() or, with exit_when_closed, that many seconds after the page went away."""
        while not self.stopped.is_set():
            try:
                await asyncio.wait_for(self.stopped.wait(), 0.25)
            except asyncio.TimeoutError:
                pass
            if (self.exit_when_closed is not None and self._closed_at is not None
                    and (self._ws is None or self._ws.closed)
                    and time.monotonic() - self._closed_at > self.exit_when_closed):
                return

    async def close(self):
        if self._ws is not None and not self._ws.closed:
            await self._ws.close()
        self.view.stop()
        if self.runner is not None:
            await self.runner.cleanup()


class Background:
    """A ViewServer on its own event loop thread (tests, the `interactive` experiment)."""

    def __init__(self, server: ViewServer):
        self.server = server
        self.loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self.loop.run_forever, name="rtbench-view-loop", daemon=True)

    def __enter__(self):
        self._thread.start()
        try:
            asyncio.run_coroutine_threadsafe(self.server.start(), self.loop).result(60)
        except BaseException:
            self._end()
            raise
        return self.server

    def _end(self):
        self.loop.call_soon_threadsafe(self.loop.stop)
        self._thread.join(10)
        self.loop.close()

    def __exit__(self, *a):
        try:
            asyncio.run_coroutine_threadsafe(self.server.close(), self.loop).result(60)
        finally:
            self._end()
