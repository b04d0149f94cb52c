"""The live view (rtbench.view): the protocol, the orbit camera, the newest-frame rule, the server
end to end through aiohttp (camera and set messages, bad messages, security checks), the scripted
orbit of the `interactive` experiment and the `rtbench view` command's errors."""

import asyncio
import json
import math
import socket
import threading
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

aiohttp = pytest.importorskip("aiohttp")

from rtbench.core.camera import PAN_LIMIT, ZOOM_RANGE, frame, orbit  # noqa: E402
from rtbench.core.errors import RtbenchError  # noqa: E402
from rtbench.core.scenes import sphere  # noqa: E402
from rtbench.view import bench, protocol  # noqa: E402
from rtbench.view.encode import Encoder  # noqa: E402
from rtbench.view.protocol import BadMessage, CameraState  # noqa: E402
from rtbench.view.server import Background, Counters, LiveView, Sender, Slot, ViewServer  # noqa: E402


# ---------------------------------------------------------------- protocol

def cam_msg(seq=1, **kw):
    m = {"t": "camera", "seq": seq, "yaw": 10.0, "pitch": -5.0, "zoom": 1.5, "pan": [0.1, -0.2]}
    m.update(kw)
    return json.dumps(m)


def test_parse_camera():
    what, c = protocol.parse(cam_msg(7))
    assert what == "camera" and c == CameraState(7, 10.0, -5.0, 1.5, (0.1, -0.2))
    _, c = protocol.parse(cam_msg(1, yaw=370.0, zoom=1e9, pan=[1e9, -1e9]))
    assert c.yaw == pytest.approx(10.0) and c.zoom == 20.0 and c.pan == (10.0, -10.0)


@pytest.mark.parametrize("raw", [
    "not json", "[1, 2]", "null", '{"t": "camera"}', cam_msg(extra=1), cam_msg(seq=-1), cam_msg(seq=True),
    cam_msg(seq=1.5), cam_msg(seq=2**60), cam_msg(yaw="1"), cam_msg(yaw=None), cam_msg(pan=[1]),
    cam_msg(pan="ab"), cam_msg().replace("10.0", "NaN"), cam_msg().replace("10.0", "Infinity"),
    '{"t": "set"}', '{"t": "set", "backend": "a", "effect": "b"}', '{"t": "set", "scene": "/etc/passwd"}',
    '{"t": "set", "backend": 3}', '{"t": "set", "backend": "' + "x" * 100 + '"}', '{"t": "load", "path": "/"}',
    "x" * (protocol.MAX_MESSAGE + 1), "[" * 100000, b"\x00\x01", 42,
])
def test_parse_bad(raw):
    with pytest.raises(BadMessage):
        protocol.parse(raw)


BIG = 10**400  # json.dumps writes it in full; float() of it overflows


def _short(v):
    return repr(v)[:16]


@pytest.mark.parametrize("field", ["yaw", "pitch", "zoom"])
@pytest.mark.parametrize("value", [BIG, -BIG, 1e308 * 10, float("nan"), "1", None, [], {}, True], ids=_short)
def test_parse_refuses_any_odd_number(field, value):
    with pytest.raises(BadMessage):
        protocol.parse(json.dumps({**json.loads(cam_msg()), field: value}))


@pytest.mark.parametrize("msg", [
    {"pan": [BIG, 0]}, {"pan": [0, -BIG]}, {"pan": [0, "x"]}, {"pan": [[], 0]}, {"pan": None}, {"pan": {}},
    {"seq": BIG}, {"seq": -BIG}, {"seq": "1"}, {"seq": None}, {"seq": 1e300}, {"t": ["camera"]}, {"t": None},
    {"t": BIG},
], ids=_short)
def test_parse_refuses_odd_camera_fields(msg):
    with pytest.raises(BadMessage):
        protocol.parse(json.dumps({**json.loads(cam_msg()), **msg}))


@pytest.mark.parametrize("key", protocol.SET_KEYS)
@pytest.mark.parametrize("value", [BIG, 1.5, float("nan"), None, [], {}, True, ["a"], "x" * 65], ids=_short)
def test_parse_refuses_odd_set_values(key, value):
    with pytest.raises(BadMessage):
        protocol.parse(json.dumps({"t": "set", key: value}))


_json = st.recursive(
    st.none() | st.booleans() | st.integers() | st.sampled_from([10**309, -10**400, 2**1024, 2**53, 2**64])
    | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=20),
    lambda kids: st.lists(kids, max_size=4) | st.dictionaries(st.text(max_size=8), kids, max_size=4),
    max_leaves=12)
_odd = st.sampled_from([10**309, -10**400, 2**1024, float("nan"), float("inf"), -1e308, 0, -0.0, 2**53])
_field = _odd | _json | st.sampled_from(["camera", "set", "shadows", "640x480"])


@st.composite
def _messages(draw):
    """Mostly messages shaped like the real ones, any field replaced or left out, or anything."""
    kind = draw(st.sampled_from(["camera", "set", "any"]))
    if kind == "any":
        m = draw(_json)
    elif kind == "camera":
        m = json.loads(cam_msg(draw(st.integers(0, 2**60))))
        for k in sorted(m):
            how = draw(st.sampled_from(["keep", "keep", "keep", "replace", "drop"]))
            if how == "replace":
                m[k] = draw(_field if k != "pan" else _field | st.lists(_field, min_size=2, max_size=2))
            elif how == "drop":
                del m[k]
    else:
        m = {"t": "set", draw(st.sampled_from([*protocol.SET_KEYS, "scene"])): draw(_field)}
    return json.dumps(m, allow_nan=True)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(raw=_messages() | st.text(max_size=200) | st.binary(max_size=50))
def test_parse_property_any_message_is_a_state_or_bad_message(raw):
    """Whatever arrives: a camera state the camera accepts, one 'set' of a short string, or
    BadMessage; never another exception (an OverflowError once locked the view out)."""
    try:
        what, value = protocol.parse(raw)
    except BadMessage as e:
        assert str(e) and "\n" not in str(e)
        return
    if what == "camera":
        assert isinstance(value.seq, int) and 0 <= value.seq <= protocol.MAX_SEQ
        for v in (value.yaw, value.pitch, value.zoom, *value.pan):
            assert isinstance(v, float) and math.isfinite(v)
        assert -180 <= value.yaw <= 180 and ZOOM_RANGE[0] <= value.zoom <= ZOOM_RANGE[1]
        assert all(-PAN_LIMIT <= p <= PAN_LIMIT for p in value.pan)
    else:
        k, v = value
        assert what == "set" and k in protocol.SET_KEYS and isinstance(v, str) and len(v) <= 64


def test_frame_packing():
    data = protocol.pack_frame({"n": 3, "seq": 9}, b"\xff\xd8jpeg")
    assert protocol.unpack_frame(data) == ({"n": 3, "seq": 9}, b"\xff\xd8jpeg")


# ---------------------------------------------------------------- the orbit camera

def test_orbit_neutral_is_frame():
    s = sphere()
    for w, h in ((64, 48), (48, 64)):
        assert orbit(s, w, h) == frame(s, w, h)
        assert orbit(s, w, h, yaw=0.0, pitch=0.0, zoom=1.0, pan=(0, 0)) == frame(s, w, h)


def test_orbit_moves_about_the_centre():
    s = sphere()
    lo, hi = (b.astype(np.float64) for b in s.bounds)
    c = 0.5 * (lo + hi)
    base = frame(s, 64, 48)
    r0 = np.linalg.norm(np.subtract(base.position, c))
    for yaw in (90.0, 180.0, -45.0):
        cam = orbit(s, 64, 48, yaw=yaw)
        assert np.linalg.norm(np.subtract(cam.position, c)) == pytest.approx(r0, rel=1e-5)
        assert cam.position[1] == pytest.approx(base.position[1], rel=1e-5)  # same height
        assert cam.light == base.light  # the light stays with the scene
    full = orbit(s, 64, 48, yaw=360.0)
    assert np.allclose(full.position, base.position, atol=1e-5)
    top = orbit(s, 64, 48, pitch=1000.0)  # clamped below the pole: still a valid camera
    assert top.position[1] > base.position[1]
    assert all(np.isfinite(top.params()))
    far = orbit(s, 64, 48, zoom=2.0)
    assert np.linalg.norm(np.subtract(far.position, c)) == pytest.approx(2 * r0, rel=1e-5)
    panned = orbit(s, 64, 48, pan=(1.0, 0.0))
    assert panned.direction == base.direction and panned.position != base.position


# ---------------------------------------------------------------- the newest-frame rule

def test_slot_keeps_only_the_newest():
    s = Slot()
    assert s.put(1) is False
    assert s.put(2) is True and s.put(3) is True
    assert s.get() == 3 and s.replaced == 2
    assert s.get(timeout=0.01) is None


def test_sender_sends_only_the_newest_when_the_socket_is_slow():
    async def main():
        gate = asyncio.Event()
        sent = []

        async def send(data):
            sent.append(protocol.unpack_frame(data)[0]["n"])
            await gate.wait()  # a page that does not read: the send does not finish

        c = Counters()
        sender = Sender(send, c)
        task = asyncio.ensure_future(sender.run())
        pkt = lambda n: {"header": {"n": n, "seq": n}, "data": b"x", "received": time.perf_counter()}  # noqa: E731
        sender.offer(pkt(1))
        await asyncio.sleep(0.01)
        for n in range(2, 11):
            sender.offer(pkt(n))
        sender.offer(pkt(5))  # an encoder that finished late
        await asyncio.sleep(0.01)
        assert sent == [1], "nothing queues behind a send that has not finished"
        gate.set()
        await asyncio.sleep(0.02)
        task.cancel()
        return sent, c

    sent, c = asyncio.run(main())
    assert sent == [1, 10]
    assert c.dropped_send == 8 and c.stale_encode == 1 and c.sent == 2


# ---------------------------------------------------------------- the server, end to end

class FakeRenderer:
    """Frames that depend on the camera, fast; ``delay`` seconds a frame."""

    scene_name = "fake"

    def __init__(self, delay=0.0, noise=False):
        self.backends = ["fake-a", "fake-b"]
        self.delay = delay
        self.noise = noise  # incompressible frames, large on the wire
        self.last_good = None
        self.calls = []

    def effects(self, name):
        return ["shadows", "ao"] if name == "fake-b" else ["shadows"]

    def render(self, name, effect, cam, width, height, notice=None):
        if self.delay:
            time.sleep(self.delay)
        self.calls.append((name, effect, cam.seq, width, height))
        if self.noise:
            img = np.random.default_rng(cam.seq % 4).integers(0, 256, (height, width, 3), dtype=np.uint8)
        else:
            img = np.zeros((height, width, 3), np.uint8)
        img[:, :, 0] = int(cam.yaw) % 256
        img[:, : width // 2, 1] = 200
        self.last_good = name
        return img, 1.25, "wall"

    def close(self):
        pass


@pytest.fixture
def server():
    view = LiveView(FakeRenderer(), 64, 48, "fake-a", resolutions=("32x24",), encode_threads=2)
    with Background(ViewServer(view, "127.0.0.1", 0)) as srv:
        yield srv


async def _ws(url, **kw):
    session = aiohttp.ClientSession()
    ws = await session.ws_connect(url.replace("http", "ws") + "ws", **kw)
    return session, ws


# Generous: a wait only ends early on a failure, and a loaded CI machine once stalled 10 s.
async def _until_frame(ws, pred=lambda h: True, timeout=60):
    end = time.monotonic() + timeout
    while True:
        msg = await ws.receive(timeout=max(0.01, end - time.monotonic()))
        if msg.type == aiohttp.WSMsgType.BINARY:
            h, img = protocol.unpack_frame(msg.data)
            if pred(h):
                return h, img
        elif msg.type != aiohttp.WSMsgType.TEXT:
            raise AssertionError(f"connection closed: {msg.type}")


def test_server_camera_messages_and_options(server):
    async def main():
        session, ws = await _ws(server.url)
        hello = json.loads((await ws.receive()).data)
        assert hello["t"] == "hello" and hello["scene"] == "fake"
        assert hello["options"] == {"resolutions": ["32x24", "64x48"], "backends": ["fake-a", "fake-b"],
                                    "effects": ["shadows"]}
        h0, _ = await _until_frame(ws)  # a new page gets a frame at once
        assert (h0["w"], h0["h"]) == (64, 48) and h0["fmt"] in ("jpeg", "png")
        assert 0 <= h0["server_ms"] < 10_000  # from the connection, not from the start of time
        await ws.send_str(cam_msg(1, yaw=90.0))
        h1, img1 = await _until_frame(ws, lambda h: h["seq"] == 1)
        for k in ("render_ms", "download_ms", "encode_ms", "server_ms", "dropped", "bad", "n", "bytes"):
            assert k in h1
        assert h1["render_ms"] == 1.25 and h1["clock"] == "wall" and h1["n"] > h0["n"]
        assert img1[:2] == b"\xff\xd8" if h1["fmt"] == "jpeg" else img1[:4] == b"\x89PNG"
        assert h1["fmt"] == h0["fmt"]  # chosen once per resolution
        await ws.send_str(json.dumps({"t": "set", "resolution": "32x24"}))
        h2, _ = await _until_frame(ws, lambda h: h["w"] == 32)
        assert h2["h"] == 24 and h2["seq"] == 1
        await ws.send_str(json.dumps({"t": "set", "backend": "fake-b"}))
        h3, _ = await _until_frame(ws, lambda h: h["backend"] == "fake-b")
        await ws.send_str(cam_msg(1, yaw=5.0))  # stale: not above the last seq
        await ws.send_str(cam_msg(2, yaw=7.0))
        await _until_frame(ws, lambda h: h["seq"] == 2)
        await ws.close()
        await session.close()
        await asyncio.sleep(0.05)  # aiohttp closes the transport a loop turn later

    asyncio.run(main())
    c = server.view.counters
    assert c.stale_camera == 1 and c.bad_messages == 0
    assert server.view.options["effects"] == ["shadows", "ao"]  # fake-b's, sent in a new hello
    assert server.view.renderer.calls[-1][:3] == ("fake-b", "shadows", 2)


def test_server_drops_and_counts_bad_messages(server):
    bad = ["nope", "{}", json.dumps({"t": "set", "scene": "/etc/passwd"}), cam_msg(1, yaw=float("nan")),
           "x" * 5000, json.dumps({"t": "camera", "seq": 1})]

    async def main():
        session, ws = await _ws(server.url)
        await ws.receive()
        await _until_frame(ws)
        for b in bad:
            await ws.send_str(b)
        await ws.send_bytes(b"\x00" * 100)
        await ws.send_str(json.dumps({"t": "set", "backend": "../../etc"}))  # well-formed, not listed
        await ws.send_str(json.dumps({"t": "set", "effect": "ao"}))  # not fake-a's
        await ws.send_str(cam_msg(3, yaw=33.0))
        h, _ = await _until_frame(ws, lambda h: h["seq"] == 3)  # still answering
        await ws.close()
        # a message over the transport's limit closes that connection; the server lives on
        await ws.close()
        session2, ws2 = await _ws(server.url)
        await ws2.receive()
        await ws2.send_str("y" * 100_000)
        msg = await ws2.receive(timeout=60)
        while msg.type in (aiohttp.WSMsgType.BINARY, aiohttp.WSMsgType.TEXT):
            msg = await ws2.receive(timeout=60)
        assert msg.type in (aiohttp.WSMsgType.CLOSE, aiohttp.WSMsgType.CLOSED, aiohttp.WSMsgType.CLOSING)
        await session2.close()
        await asyncio.sleep(0.2)
        session3, ws3 = await _ws(server.url)
        await ws3.receive()
        await ws3.send_str(cam_msg(4))
        await _until_frame(ws3, lambda h: h["seq"] == 4)
        await ws3.close()
        await session.close()
        await session3.close()
        return h

    h = asyncio.run(main())
    c = server.view.counters
    assert h["bad"] == len(bad) + 1
    assert c.bad_messages == len(bad) + 2  # + the oversized one that closed its connection
    assert c.rejected == 2
    assert server.view.state.effect == "shadows" and server.view.state.backend == "fake-a"


async def _text_until(ws, pred, timeout=60):
    end = time.monotonic() + timeout
    while True:
        msg = await ws.receive(timeout=max(0.01, end - time.monotonic()))
        if msg.type == aiohttp.WSMsgType.TEXT:
            m = json.loads(msg.data)
            if pred(m):
                return m
        elif msg.type != aiohttp.WSMsgType.BINARY:
            raise AssertionError(f"connection closed: {msg.type}")


def test_server_refuses_odd_messages_in_one_line_and_never_locks_the_view_out(server, monkeypatch):
    """A 400-digit yaw once raised OverflowError in the handler and kept the page's slot taken:
    every page after it got 409 until a restart. Each odd message gets a one-line refusal on its
    socket; the slot is released however the handler ends."""
    odd = [cam_msg(1, yaw=BIG), cam_msg(1, pitch=-BIG), cam_msg(1, zoom=BIG), cam_msg(1, pan=[BIG, 0]),
           cam_msg(BIG), json.dumps({"t": "set", "backend": BIG}), json.dumps({"t": BIG}),
           cam_msg(1).replace("10.0", "1e999")]

    async def main():
        session, ws = await _ws(server.url)
        await ws.receive()
        for raw in odd:
            await ws.send_str(raw)
            m = await _text_until(ws, lambda m: m["t"] == "notice")
            assert m["message"].startswith("message refused: ") and "\n" not in m["message"], m
        await ws.send_str(cam_msg(5, yaw=1.0))
        await _until_frame(ws, lambda h: h["seq"] == 5)  # the socket still works
        # a fault of the server's own while handling a message: refused too, the socket lives
        monkeypatch.setattr(server.view, "set_camera", lambda *a: 1 / 0)
        await ws.send_str(cam_msg(6))
        m = await _text_until(ws, lambda m: m["t"] == "notice")
        assert m["message"] == "message refused: ZeroDivisionError", m
        monkeypatch.undo()
        await ws.close()
        await session.close()
        for _ in range(3):  # the next pages are let in, one at a time
            session, ws = await _ws(server.url)
            assert json.loads((await ws.receive()).data)["t"] == "hello"
            await ws.close()
            await session.close()

    asyncio.run(main())
    assert server.view.counters.bad_messages == len(odd) + 1


def test_the_slot_is_released_however_the_handler_ends(server, monkeypatch):
    """A handler that ends in an exception (here: the hello cannot be sent) frees the slot."""
    async def main():
        monkeypatch.setattr(server.view, "hello", lambda: 1 / 0)
        session, ws = await _ws(server.url)
        msg = await ws.receive(timeout=60)
        assert msg.type in (aiohttp.WSMsgType.CLOSE, aiohttp.WSMsgType.CLOSED, aiohttp.WSMsgType.CLOSING)
        await session.close()
        monkeypatch.undo()
        session, ws = await _ws(server.url)
        assert json.loads((await ws.receive(timeout=60)).data)["t"] == "hello"
        await ws.close()
        await session.close()

    asyncio.run(main())


def test_server_refuses_foreign_pages_and_a_second_page(server):
    async def main():
        async with aiohttp.ClientSession() as s:
            async with s.get(server.url) as r:
                assert r.status == 200 and "view.js" in await r.text()
            async with s.get(server.url + "view.js") as r:
                assert r.status == 200
            async with s.get(server.url, headers={"Host": "evil.example:80"}) as r:
                assert r.status == 403  # DNS rebinding
            with pytest.raises(aiohttp.WSServerHandshakeError):
                await s.ws_connect(server.url.replace("http", "ws") + "ws", headers={"Origin": "http://evil.example"})
            async with s.get(server.url + "etc/passwd") as r:
                assert r.status == 404
            ws = await s.ws_connect(server.url.replace("http", "ws") + "ws",
                                    headers={"Origin": server.url.rstrip("/")})
            with pytest.raises(aiohttp.WSServerHandshakeError) as e:
                await s.ws_connect(server.url.replace("http", "ws") + "ws")
            assert e.value.status == 409
            await ws.close()

    asyncio.run(main())


def _raw_request(port, head: bytes) -> bytes:
    with socket.create_connection(("127.0.0.1", port), timeout=30) as s:
        s.sendall(head)
        data = b""
        while b"\r\n\r\n" not in data:
            chunk = s.recv(4096)
            if not chunk:
                break
            data += chunk
        return data


def test_an_oversized_request_header_is_one_line_on_the_terminal_at_most(server, capfd):
    """A 20 KB header gets aiohttp's 400; the view's terminal once showed a full traceback for each."""
    for _ in range(5):
        got = _raw_request(server.port, b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Big: " + b"a" * 20000 + b"\r\n\r\n")
        assert got.startswith(b"HTTP/1.") and b" 400 " in got.split(b"\r\n")[0]
    time.sleep(0.2)
    err = capfd.readouterr().err
    assert "Traceback" not in err
    lines = [x for x in err.splitlines() if x.strip()]
    assert len(lines) == 1 and "refused a request" in lines[0] and "400" in lines[0], err
    assert len(lines[0]) < 300


def _security_headers_ok(r):
    assert r.headers.get("X-Frame-Options") == "DENY", dict(r.headers)
    assert "frame-ancestors 'none'" in r.headers.get("Content-Security-Policy", ""), dict(r.headers)


def test_every_response_forbids_framing(server):
    async def main():
        async with aiohttp.ClientSession() as s:
            for path, headers, status in [("", {}, 200), ("view.js", {}, 200), ("nope", {}, 404),
                                          ("", {"Host": "evil.example"}, 403), ("ws", {}, 400)]:
                async with s.get(server.url + path, headers=headers) as r:
                    assert r.status == status, (path, r.status)
                    _security_headers_ok(r)
            ws = await s.ws_connect(server.url.replace("http", "ws") + "ws")
            async with s.get(server.url + "ws", headers={"Upgrade": "websocket", "Connection": "Upgrade",
                                                          "Sec-WebSocket-Version": "13",
                                                          "Sec-WebSocket-Key": "dGhlIHNhbXBsZSBub25jZQ=="}) as r:
                assert r.status == 409
                _security_headers_ok(r)
            await ws.close()

    asyncio.run(main())


def test_the_host_check_holds_on_every_address():
    """Listening on 0.0.0.0 once turned the Host check off: a DNS-rebinding page (Host
    evil.example, its own Origin) was served. The allow-list: localhost names, the machine's own
    names and addresses, and what --allow-host names."""
    view = LiveView(FakeRenderer(), 64, 48, "fake-a", resolutions=("32x24",), encode_threads=1)
    with Background(ViewServer(view, "0.0.0.0", 0, allow_hosts=["view.lan", "Rig.Example."])) as srv:
        port = srv.port

        async def main():
            async with aiohttp.ClientSession() as s:
                def get(host, origin=None):
                    h = {"Host": host, **({"Origin": origin} if origin else {})}
                    return s.get(f"http://127.0.0.1:{port}/", headers=h)

                for host in (f"evil.example:{port}", "evil.example", f"127.0.0.1.evil.example:{port}",
                             f"view.lan.evil:{port}", f"view.lan:{port + 1}", "", f"localhost:{port}@evil"):
                    async with get(host, f"http://{host}") as r:
                        assert r.status == 403, host
                for host in (f"127.0.0.1:{port}", f"localhost:{port}", "localhost", f"view.lan:{port}",
                             f"VIEW.LAN:{port}", f"rig.example:{port}", f"{socket.gethostname()}:{port}"):
                    async with get(host, f"http://{host}") as r:
                        assert r.status == 200, host
                        _security_headers_ok(r)
                with pytest.raises(aiohttp.WSServerHandshakeError) as e:
                    await s.ws_connect(f"ws://127.0.0.1:{port}/ws",
                                       headers={"Host": f"evil.example:{port}", "Origin": f"http://evil.example:{port}"})
                assert e.value.status == 403

        asyncio.run(main())


def test_allow_host_names_are_checked():
    view = LiveView(FakeRenderer(), 64, 48, "fake-a", resolutions=("32x24",), encode_threads=1)
    for bad in ("", "a b", "evil.example/x", "x:80", "-x"):
        with pytest.raises(RtbenchError, match="--allow-host"):
            ViewServer(view, "0.0.0.0", 0, allow_hosts=[bad])


def test_slow_page_gets_fewer_fresher_frames():
    """A page that does not read while the camera moves: no queue builds up (the frames, ~0.5 MB
    each, soon fill the socket's buffers); when it reads again it gets the newest camera's frame
    after the few the buffers held."""
    view = LiveView(FakeRenderer(delay=0.002, noise=True), 512, 384, "fake-a", resolutions=(), encode_threads=1)
    with Background(ViewServer(view, "127.0.0.1", 0)) as srv:
        async def main():
            session, ws = await _ws(srv.url)
            await ws.receive()
            for i in range(1, 301):
                await ws.send_str(cam_msg(i, yaw=float(i)))
                await asyncio.sleep(0.001)
            await asyncio.sleep(0.5)  # not reading
            got = []
            while True:
                h, _ = await _until_frame(ws)
                got.append(h["seq"])
                if h["seq"] == 300:
                    break
            await ws.close()
            await session.close()
            return got

        got = asyncio.run(main())
    c = view.counters
    assert got[-1] == 300 and len(got) < 150, (len(got), c)
    assert c.dropped_render + c.dropped_send > 0
    assert c.sent < c.rendered


def test_port_in_use_is_one_line():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(RtbenchError, match=f"port {port} on 127.0.0.1 is in use"):
            ViewServer.check_port("127.0.0.1", port)
        view = LiveView(FakeRenderer(), 32, 24, "fake-a", resolutions=())
        with pytest.raises(RtbenchError, match="in use"):
            with Background(ViewServer(view, "127.0.0.1", port)):
                pass
    assert threading.active_count() < 50


def test_encoder_chooses_by_measured_time():
    enc = Encoder()
    img = np.random.default_rng(0).integers(0, 255, (48, 64, 3), dtype=np.uint8)
    fmt, data, ms = enc.encode(img)
    assert fmt in ("jpeg", "png") and ms >= 0 and len(data) > 0
    times = enc.measured[(64, 48)]
    assert enc.chosen[(64, 48)] == min(times, key=times.get)
    rgbx = np.concatenate([img, np.zeros((48, 64, 1), np.uint8)], axis=2)
    for name in enc.encoders:
        one = Encoder(only=name)
        a, b = one.encode(img), one.encode(rgbx)
        assert a[0] == b[0] and len(b[1]) > 0  # the 4th byte ignored


# ---------------------------------------------------------------- the scripted orbit

def test_bench_orbit_through_the_protocol():
    rows = bench.measure(FakeRenderer(delay=0.001), "fake-a", 64, 48, steps=24, warmup=2)
    (r,) = rows
    assert r["steps"] == 24 and r["frames"] == 24  # window 1: every step its own frame
    assert r["delivered_fps"] > 0 and 0 < r["latency_p50_ms"] <= r["latency_p95_ms"]
    assert r["render_ms"] == 1.25 and r["encode_ms"] >= 0 and r["transfer_ms"] is not None
    assert r["usable"] == (r["delivered_fps"] >= bench.USABLE_FPS and r["latency_p95_ms"] <= bench.USABLE_P95_MS)
    assert r["encoder"] and r["bad_messages"] == 0
    rows = bench.measure(FakeRenderer(delay=0.001), "fake-a", 64, 48, steps=24, window=3, warmup=1)
    assert rows[0]["frames"] <= 24 and rows[0]["window"] == 3


@pytest.mark.slow
def test_bench_numba_sphere():
    from rtbench.view.render import Renderer

    r = Renderer(sphere(), "sphere", ["numba"])
    try:
        (row,) = bench.measure(r, "numba", 96, 64, steps=12, warmup=1)
    finally:
        r.close()
    assert row["frames"] == 12 and row["clock"] == "wall" and row["render_ms"] > 0


# ---------------------------------------------------------------- the command

def test_view_command_errors(capsys):
    from rtbench.cli import main

    assert main(["view", "--scene", "sphere", "--backend", "nope", "--no-browser"]) != 0
    assert "unknown backend" in capsys.readouterr().err
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        assert main(["view", "--scene", "sphere", "--no-browser", "--port", str(port)]) != 0
        err = capsys.readouterr().err.strip().splitlines()
        assert err[-1] == f"rtbench: error: port {port} on 127.0.0.1 is in use; choose another with --port"
    assert main(["view", "--scene", "sphere", "--no-browser", "--width", "0"]) != 0
    assert "resolution" in capsys.readouterr().err
    assert main(["view", "--scene", "sphere", "--no-browser", "--port", "0", "--allow-host", "evil.example/x"]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--allow-host: 'evil.example/x' is not a host name" in err[0], err


# ---------------------------------------------------------------- backends' frames for the view

def test_render_view_is_renders_image(backend):
    """Every backend's render_view (numba: its own kernel, rays made in place, no counters; cuda,
    cuda-thesis, warp, optix: the device image) gives render()'s image (GPU backends: on the device run)."""
    from rtbench.core.scenes import plane
    from rtbench.view.encode import to_host

    for sc in (sphere(), plane(32)):
        prep = backend.prepare(sc)
        for w, h in ((64, 48), (37, 23)):
            for cam in (frame(sc, w, h), orbit(sc, w, h, yaw=77.0, pitch=-20.0, zoom=0.7, pan=(0.1, 0.2))):
                img, ms = backend.render_view(prep, cam, w, h)
                host, _ = to_host(img)
                assert ms >= 0 and np.array_equal(host[:, :, :3], backend.render(prep, cam, w, h).image)


def _start_view(*extra):
    import re
    import subprocess
    import sys

    import signal

    # The child takes Ctrl-C as in a terminal even where the suite runs with SIGINT ignored (a
    # shell's background job, `.ci/run &`): an ignored signal is inherited across exec, a handler is not.
    ignored = signal.getsignal(signal.SIGINT) == signal.SIG_IGN
    if ignored:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        p = subprocess.Popen([sys.executable, "-m", "rtbench.cli", "view", "--scene", "sphere", "--backend", "numba",
                              "--width", "64", "--height", "48", "--port", "0", "--no-browser", *extra],
                             stderr=subprocess.PIPE, text=True)
    finally:
        if ignored:
            signal.signal(signal.SIGINT, signal.SIG_IGN)
    lines = []
    for line in p.stderr:
        lines.append(line)
        m = re.search(r"(http://127\.0\.0\.1:\d+/)", line)
        if m:
            return p, m.group(1), lines
    p.wait(30)
    raise AssertionError("".join(lines))


@pytest.mark.slow
def test_view_command_stops_when_the_page_closes_and_on_ctrl_c():
    import signal

    p, url, _ = _start_view()
    try:
        async def page():
            session, ws = await _ws(url)
            await ws.receive()
            await _until_frame(ws)
            await ws.close()
            await session.close()

        asyncio.run(page())
        assert p.wait(30) == 0
        assert "stopped (1 frames sent" in p.stderr.read()
    finally:
        p.kill() if p.poll() is None else None
    p, url, _ = _start_view("--keep")
    try:
        time.sleep(0.5)
        p.send_signal(signal.SIGINT)
        assert p.wait(30) == 0
        assert "stopped" in p.stderr.read()
    finally:
        p.kill() if p.poll() is None else None
