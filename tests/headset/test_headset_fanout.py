"""WebSocketFanout with real `websockets` clients and raw sockets on loopback."""

from __future__ import annotations

import base64
import contextlib
import json
import os
import socket
import struct
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from softtwin.gateway.websocket import FanoutError, WebSocketFanout, bundled_webxr_dir, encode_frame

RIG_TOPIC = "softtwin/f1/rig"
STATUS_TOPIC = "softtwin/f1/status"
ARM_TOPIC = "softtwin/f1/armature"


def _wait(predicate, timeout_s: float = 10.0, what: str = "condition") -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return
        time.sleep(0.01)
    raise AssertionError(f"timed out waiting for {what}")


def _arm(seq: int, pad: int = 0) -> str:
    return json.dumps({"header": {"seq": seq, "stamp": {"secs": 1, "nsecs": 2}, "frame_id": "f1/base"},
                       "name": ["bone_00"], "pad": "x" * pad,
                       "poses": [{"position": {"x": 0.0, "y": 0.0, "z": 0.0},
                                  "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}]})


@pytest.fixture
def fanout(tmp_path: Path):
    (tmp_path / "index.html").write_text("<!doctype html><title>t</title>")
    (tmp_path / "app.js").write_text("export const x = 1;")
    (tmp_path.parent / "secret.txt").write_text("outside the static dir")
    f = WebSocketFanout("127.0.0.1", 0, tmp_path, {"/rig/f1.glb": b"glTF\x02\x00\x00\x00rest"})
    port = f.start()
    f.url = f"ws://127.0.0.1:{port}/ws"
    f.http = f"http://127.0.0.1:{port}"
    yield f
    f.close()


def _recv_json(ws, timeout_s: float = 5.0) -> dict:
    return json.loads(ws.recv(timeout=timeout_s))


def _get(url: str) -> tuple[int, str, bytes]:
    try:
        with urllib.request.urlopen(url, timeout=5) as r:
            return r.status, r.headers.get("Content-Type"), r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.headers.get("Content-Type"), e.read()


def test_retained_topics_first_then_live_messages(fanout):
    fanout.publish(RIG_TOPIC, b'{"robot":"f1","name":["bone_00"]}', retain=True)
    fanout.publish(STATUS_TOPIC, '{"robot":"f1","state":"online"}', retain=True)
    fanout.publish(ARM_TOPIC, _arm(1))  # live, before the client: not replayed
    with connect(fanout.url) as ws:
        first, second = _recv_json(ws), _recv_json(ws)
        assert [first["topic"], second["topic"]] == [RIG_TOPIC, STATUS_TOPIC]
        assert first["payload"] == {"robot": "f1", "name": ["bone_00"]}
        assert second["payload"]["state"] == "online"
        _wait(lambda: fanout.stats().clients == 1, what="the client to register")
        for seq in (2, 3, 4):
            fanout.publish(ARM_TOPIC, _arm(seq))
            msg = _recv_json(ws)
            assert msg["topic"] == ARM_TOPIC and msg["payload"]["header"]["seq"] == seq
        fanout.publish(STATUS_TOPIC, '{"robot":"f1","state":"offline"}', retain=True)
        assert _recv_json(ws)["payload"]["state"] == "offline"
    with connect(fanout.url) as late:  # a late client gets the newest retained state only
        assert _recv_json(late)["payload"]["name"] == ["bone_00"]
        assert _recv_json(late)["payload"]["state"] == "offline"
        with pytest.raises(TimeoutError):
            late.recv(timeout=0.3)


def test_payload_is_embedded_verbatim_as_json():
    frame = encode_frame(ARM_TOPIC, _arm(7).encode())
    assert json.loads(frame) == {"topic": ARM_TOPIC, "payload": json.loads(_arm(7))}
    for bad in (b"\xff\xfe", "{not json", '{"x": NaN}', "", 12):
        with pytest.raises(ValueError):
            encode_frame(ARM_TOPIC, bad)
    with pytest.raises(ValueError):
        encode_frame("", "{}")


class StalledClient:
    """A WebSocket client on a bare socket that completes the handshake and then reads nothing until
    told to (a background tab, a stalled Wi-Fi link): TCP back-pressure reaches the server at once."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket()
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 32 * 1024)  # no receive autotuning
        self.sock.connect(("127.0.0.1", port))
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall((f"GET /ws HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
                           f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
                           "Sec-WebSocket-Version: 13\r\n\r\n").encode())
        head = b""
        while not head.endswith(b"\r\n\r\n"):  # byte by byte: no frame byte is read with the head
            head += self.sock.recv(1)
        assert head.startswith(b"HTTP/1.1 101"), head
        self.buf = b""

    def _read(self, n: int) -> bytes:
        while len(self.buf) < n:
            chunk = self.sock.recv(1 << 16)
            if not chunk:
                raise EOFError("the server closed the connection")
            self.buf += chunk
        out, self.buf = self.buf[:n], self.buf[n:]
        return out

    def recv_text(self, timeout_s: float = 5.0) -> str:
        self.sock.settimeout(timeout_s)
        while True:
            b0, b1 = self._read(2)
            length = b1 & 0x7F
            if length == 126:
                (length,) = struct.unpack(">H", self._read(2))
            elif length == 127:
                (length,) = struct.unpack(">Q", self._read(8))
            payload = self._read(length)
            if b0 & 0x0F == 1:
                return payload.decode()

    def close(self) -> None:
        self.sock.close()


def test_slow_client_gets_latest_not_a_backlog(fanout):
    """A client that stops reading builds no queue: once TCP back-pressure holds the server's send,
    new messages replace the pending one, a fast client is not held up, and the slow one catches up
    with the newest."""
    n = 300  # 300 x 64 KiB = 19 MiB, far beyond the socket buffers (32 KiB here, at most 4 MiB there)
    port = int(fanout.url.split(":")[2].split("/")[0])
    slow = StalledClient(port)
    try:
        with connect(fanout.url, max_size=2**20) as fast:
            _wait(lambda: fanout.stats().clients == 2, what="both clients")
            got_fast: list[int] = []

            def read_fast():
                while not got_fast or got_fast[-1] != n:
                    got_fast.append(_recv_json(fast)["payload"]["header"]["seq"])

            reader = threading.Thread(target=read_fast, daemon=True)
            reader.start()
            for seq in range(1, n + 1):
                fanout.publish(ARM_TOPIC, _arm(seq, pad=64 * 1024))
                time.sleep(0.0005)
            reader.join(30)
            assert got_fast and got_fast[-1] == n, "the fast client is held up by the slow one"
            assert got_fast == sorted(got_fast)
        assert fanout.stats().frames_replaced > 0, fanout.stats()
        got_slow = []
        while not got_slow or got_slow[-1] != n:
            got_slow.append(json.loads(slow.recv_text())["payload"]["header"]["seq"])
        assert got_slow == sorted(got_slow)
        assert len(got_slow) < n, "the slow client received every message: no latest-wins"
        with pytest.raises(TimeoutError):
            slow.recv_text(timeout_s=0.3)
    finally:
        slow.close()


def test_garbage_from_clients(fanout):
    fanout.publish(STATUS_TOPIC, '{"state":"online"}', retain=True)
    with connect(fanout.url) as ws:
        assert _recv_json(ws)["topic"] == STATUS_TOPIC
        ws.send(b"\x00\x01binary garbage")
        ws.send("text nobody asked for")
        _wait(lambda: fanout.stats().client_frames_ignored == 2, what="ignored frames")
        fanout.publish(ARM_TOPIC, _arm(5))
        assert _recv_json(ws)["payload"]["header"]["seq"] == 5  # still served
    with connect(fanout.url, max_size=2**20) as huge:
        huge.recv(timeout=5)
        huge.send(b"\x00" * (1024 * 1024))
        with pytest.raises(ConnectionClosed) as closed:
            while True:
                huge.recv(timeout=5)
    assert closed.value.rcvd is not None and closed.value.rcvd.code == 1009
    with pytest.raises(InvalidStatus) as refused:
        connect(fanout.url.replace("/ws", "/elsewhere"))
    assert refused.value.response.status_code == 404
    host, port = "127.0.0.1", int(fanout.url.split(":")[2].split("/")[0])
    for raw in (b"\x16\x03\x01\x02\x00garbage-tls-hello\r\n\r\n", b"POST /ws HTTP/1.1\r\nHost: x\r\n\r\n",
                b"GET " + b"/a" * 20000 + b" HTTP/1.1\r\n\r\n", b"GET /ws HTTP/1.1\r\n"):
        with socket.create_connection((host, port), timeout=5) as s:
            s.sendall(raw)
            s.shutdown(socket.SHUT_WR)
            s.settimeout(5)
            while s.recv(65536):
                pass
    with connect(fanout.url) as again:  # the server is still there
        assert _recv_json(again)["topic"] == STATUS_TOPIC


def test_http_get_page_files_and_bad_paths(fanout):
    status, ctype, body = _get(fanout.http + "/")
    assert status == 200 and ctype.startswith("text/html") and body.startswith(b"<!doctype html>")
    status, ctype, _ = _get(fanout.http + "/app.js")
    assert status == 200 and ctype.startswith("text/javascript")
    status, ctype, body = _get(fanout.http + "/rig/f1.glb")
    assert (status, ctype, body) == (200, "model/gltf-binary", b"glTF\x02\x00\x00\x00rest")
    fanout.add_file("/rig/f2.glb", b"glTF-two", "model/gltf-binary")
    assert _get(fanout.http + "/rig/f2.glb")[2] == b"glTF-two"
    for bad in ("/missing.html", "/../secret.txt", "/%2e%2e/secret.txt", "/rig/none.glb", "/rig/"):
        assert _get(fanout.http + bad)[0] == 404, bad
    assert _get(fanout.http + "/ws")[0] == 426
    assert fanout.stats().http_not_found >= 5


def test_bundled_page_is_served_when_no_static_dir(tmp_path):
    page = (bundled_webxr_dir() / "index.html").read_bytes()
    with WebSocketFanout("127.0.0.1", 0, None, {}) as f:
        status, _, body = _get(f"http://127.0.0.1:{f.port}/")
        assert status == 200 and body == page
        status, ctype, body = _get(f"http://127.0.0.1:{f.port}/vendor/three/build/three.module.js")
        assert status == 200 and ctype.startswith("text/javascript") and b"three.core.js" in body


def test_close_with_clients_connected(fanout):
    with contextlib.ExitStack() as stack:
        clients = [stack.enter_context(connect(fanout.url)) for _ in range(3)]
        _wait(lambda: fanout.stats().clients == 3, what="three clients")
        fanout.close()
        for ws in clients:
            with pytest.raises(ConnectionClosed) as closed:
                ws.recv(timeout=5)
            assert closed.value.rcvd is not None and closed.value.rcvd.code == 1001
    assert not any(t.name == "softtwin-websocket" and t.is_alive() for t in threading.enumerate())
    fanout.publish(ARM_TOPIC, _arm(9))  # after close: no error, nobody to deliver to
    fanout.close()  # idempotent


def test_bad_configuration_and_taken_port():
    with pytest.raises(FanoutError):
        WebSocketFanout("127.0.0.1", 70000, None, {})
    with pytest.raises(FanoutError):
        WebSocketFanout("", 0, None, {})
    with pytest.raises(FanoutError):
        WebSocketFanout("127.0.0.1", 0, None, {"rig.glb": b""})
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        f = WebSocketFanout("127.0.0.1", taken.getsockname()[1], None, {})
        with pytest.raises(FanoutError, match="cannot listen"):
            f.start()
        f.close()
    f = WebSocketFanout("127.0.0.1", 0, None, {})
    f.start()
    try:
        with pytest.raises(FanoutError, match="already started"):
            f.start()
    finally:
        f.close()


def test_publish_from_many_threads(fanout):
    """Four threads publish on their own topics at once: every frame arrives whole, each topic's
    sequence only goes up, and the client ends on each topic's last message."""
    n, topics = 400, [f"softtwin/r{i}/armature" for i in range(4)]
    with connect(fanout.url, max_size=2**20) as ws:
        _wait(lambda: fanout.stats().clients == 1, what="the client")

        def publish(topic: str) -> None:
            for seq in range(1, n + 1):
                fanout.publish(topic, _arm(seq))

        threads = [threading.Thread(target=publish, args=(t,)) for t in topics]
        for t in threads:
            t.start()
        last = dict.fromkeys(topics, 0)
        while any(v != n for v in last.values()):
            msg = _recv_json(ws)
            seq = msg["payload"]["header"]["seq"]
            assert seq > last[msg["topic"]], f"{msg['topic']} went from {last[msg['topic']]} to {seq}"
            last[msg["topic"]] = seq
        for t in threads:
            t.join()
    assert fanout.stats().published == 4 * n
    # every frame is either sent or replaced by a newer one, exactly once (the counter of the last
    # send may trail the client's receive by a moment)
    _wait(lambda: fanout.stats().frames_sent + fanout.stats().frames_replaced == 4 * n, what="the counters")
    stats = fanout.stats()
    assert stats.frames_sent + stats.frames_replaced == 4 * n
