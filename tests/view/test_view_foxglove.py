"""`softtwin view --live --foxglove`: the live bus over the Foxglove WebSocket protocol, received by a
client of the protocol (over `websockets`), over real Zenoh on loopback with free ports."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import struct
import subprocess
import threading
import time

import numpy as np
import pytest
import websockets
from mcap_ros2._dynamic import generate_dynamic

from softtwin import keys, msgs
from softtwin.bus.publisher import StreamPublisher
from softtwin.pipeline.runner import Pipeline, PipelineConfig
from softtwin.profiles import load_profile
from softtwin.record import layout
from softtwin.view.foxglove_live import PROTOCOL, FoxgloveBridge, FoxgloveConfig
from st_helpers import free_port, softtwin_cmd

PROFILE = load_profile("bellows-finger")
ROBOT = "fx1"
MESSAGE_DATA = 0x01


async def receive(url: str, topics: set[str], per_topic: int, timeout_s: float = 30.0):
    """Subscribe to `topics` as they are advertised; (advertised channels by topic, payloads by topic)."""
    channels: dict[int, dict] = {}
    subscribed: dict[int, int] = {}
    got: dict[str, list[tuple[int, bytes]]] = {t: [] for t in topics}
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    async with websockets.connect(url, subprotocols=[PROTOCOL], max_size=None, open_timeout=10) as ws:
        while any(len(v) < per_topic for v in got.values()):
            left = end - loop.time()
            if left <= 0:
                break
            try:
                frame = await asyncio.wait_for(ws.recv(), left)
            except asyncio.TimeoutError:
                break
            if isinstance(frame, str):
                op = json.loads(frame)
                if op["op"] == "advertise":
                    new = []
                    for ch in op["channels"]:
                        channels[ch["id"]] = ch
                        if ch["topic"] in topics and ch["id"] not in subscribed.values():
                            sid = len(subscribed) + 1
                            subscribed[sid] = ch["id"]
                            new.append({"id": sid, "channelId": ch["id"]})
                    if new:
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
            elif frame[0] == MESSAGE_DATA:
                sid, log_time = struct.unpack_from("<IQ", frame, 1)
                got[channels[subscribed[sid]]["topic"]].append((log_time, bytes(frame[13:])))
    return {c["topic"]: c for c in channels.values()}, got


def wait_for(pred, timeout_s: float = 20.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and not pred():
        time.sleep(0.02)
    return pred()


class Publisher(threading.Thread):
    """Markers at 50 Hz into a real shape -> skin -> viz pipeline, until stopped."""

    def __init__(self, session, registry):
        super().__init__(daemon=True)
        self.pub = StreamPublisher(session, keys.data_key(ROBOT, "markers"), msgs.MARKER_SET, registry)
        self.stop = threading.Event()

    @staticmethod
    def bent(k: int) -> np.ndarray:
        """The markers on an arc of radius 60 + k mm after the rigid base (2-D)."""
        s = np.array(PROFILE.markers.rest_s_mm)
        r = 60.0 + k
        th = np.clip((s - 15.0) / r, 0.0, None)
        x = np.where(s <= 15.0, s, 15.0 + r * np.sin(th))
        return np.c_[x, np.where(s <= 15.0, 0.0, r * (1 - np.cos(th)))].ravel()

    def run(self) -> None:
        k = 0
        while not self.stop.wait(0.02):
            self.pub.put({"header": msgs.header(time.time_ns(), "base"), "source": "ffnn", "units": "mm", "dims": 2,
                          "ids": np.arange(6, dtype=np.uint32), "positions": self.bent(k % 40)})
            k += 1


@pytest.fixture
def live(zenoh_pair, registry):
    """A pipeline (shape, skin, viz) on session a fed with markers; session b for the bridge."""
    a, b, endpoint = zenoh_pair
    pipeline = Pipeline(a, PROFILE, ROBOT, registry,
                        PipelineConfig(source="none", mesh_vertices=1000, stages=("shape", "skin", "viz")))
    feeder = Publisher(a, registry)
    feeder.start()
    yield a, b, endpoint, registry
    feeder.stop.set()
    feeder.join(timeout=5)
    feeder.pub.close()
    pipeline.close()


def test_bridge_serves_the_live_channels_as_recorded(live):
    a, b, _, registry = live
    port = free_port()
    bridge = FoxgloveBridge(b, FoxgloveConfig(robot=ROBOT, port=port), registry)
    json_pub = a.declare_publisher(keys.custom_data_key(ROBOT, "notes"), encoding="application/json")
    raw_pub = a.declare_publisher(keys.custom_data_key(ROBOT, "raw"), encoding="application/octet-stream")
    try:
        assert bridge.port == port and bridge.url == f"ws://127.0.0.1:{port}"
        topics = {keys.data_key(ROBOT, s) for s in ("viz/markers", "viz/tf", "markers", "armature", "mesh")}
        topics.add(keys.custom_data_key(ROBOT, "notes"))
        stop = threading.Event()

        def notes():
            while not stop.wait(0.05):
                json_pub.put(b'{"note": "hello"}')
                raw_pub.put(b"\x00\x01opaque")

        threading.Thread(target=notes, daemon=True).start()
        try:
            channels, got = asyncio.run(receive(bridge.url, topics, per_topic=3))
        finally:
            stop.set()
        for topic in topics:
            assert len(got[topic]) >= 3, (topic, {t: len(v) for t, v in got.items()}, bridge.summary())
        for stream in ("viz/markers", "viz/tf", "markers", "armature", "mesh"):
            key = keys.data_key(ROBOT, stream)
            type_name = keys.stream(stream).type_name
            spec = layout.resolve_channel(key, registry.zenoh_encoding(type_name), "softtwin-seq-v1", registry)
            ch = channels[key]
            assert (ch["encoding"], ch["schemaName"], ch["schemaEncoding"]) == ("cdr", type_name, "ros2msg")
            assert ch["schema"] == spec.schema_text and ch["metadata"] == spec.metadata()
            for _, payload in got[key]:
                registry.decode(type_name, payload)
        notes_ch = channels[keys.custom_data_key(ROBOT, "notes")]
        assert notes_ch["encoding"] == "json" and json.loads(got[notes_ch["topic"]][0][1]) == {"note": "hello"}
        ma = generate_dynamic(msgs.MARKER_ARRAY, channels[keys.data_key(ROBOT, "viz/markers")]["schema"])[
            msgs.MARKER_ARRAY](got[keys.data_key(ROBOT, "viz/markers")][-1][1])
        assert {m.ns for m in ma.markers} >= {"mesh", "markers/predicted", "spline", "bones"}
        log_times = [t for t, _ in got[keys.data_key(ROBOT, "markers")]]
        assert all(abs(t - time.time_ns()) < 60e9 for t in log_times)  # receive time, Unix ns
        summary = bridge.summary()
        assert summary["forwarded"] > 0 and summary["subscriptions"] >= len(topics)
        # bytes of an unknown encoding: foxglove-sdk has no schemaless channel but JSON, so not served (counted)
        assert keys.custom_data_key(ROBOT, "raw") not in channels
        assert summary["no_channel"] == 1 and summary["dropped_no_channel"] > 1
    finally:
        raw_pub.undeclare()
        json_pub.undeclare()
        bridge.close()


async def hostile(url: str) -> None:
    """A client that speaks garbage: binary junk, broken JSON, unknown ops and ids, a huge frame, then vanishes."""
    async with websockets.connect(url, subprotocols=[PROTOCOL], max_size=None) as ws:
        for frame in (b"\xff" * 64, "{not json", json.dumps({"op": "subscribe", "subscriptions": [
                {"id": 1, "channelId": 987654}]}), json.dumps({"op": "nonsense"}),
                json.dumps({"op": "subscribe", "subscriptions": "all"}), "x" * (2 << 20),
                json.dumps({"op": "unsubscribe", "subscriptionIds": [5, 6, 7]})):
            try:
                await ws.send(frame)
            except websockets.ConnectionClosed:
                return
        ws.transport.abort()
    # and one that never completes the handshake
    _, writer = await asyncio.open_connection("127.0.0.1", int(url.rsplit(":", 1)[1]))
    writer.write(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n" + os.urandom(256))
    await writer.drain()
    writer.close()


def test_hostile_clients_do_not_stop_the_server(live):
    _, b, _, registry = live
    bridge = FoxgloveBridge(b, FoxgloveConfig(robot=ROBOT, port=0), registry)
    try:
        url = bridge.url
        for _ in range(2):
            try:
                asyncio.run(hostile(url))
            except (OSError, websockets.WebSocketException):
                pass
        topic = keys.data_key(ROBOT, "viz/tf")
        _, got = asyncio.run(receive(url, {topic}, per_topic=3))
        assert len(got[topic]) >= 3, bridge.summary()
    finally:
        bridge.close()


def test_config_refusals():
    for kwargs in ({"robot": "../x"}, {"port": 70000}, {"host": ""}, {"message_backlog": 0}):
        with pytest.raises(ValueError):
            FoxgloveConfig(**kwargs)


def test_cli_serves_the_live_bus(live, tmp_path):
    _, _, endpoint, _ = live
    port = free_port()
    proc = subprocess.Popen(softtwin_cmd("view", "--live", "--foxglove", "--port", str(port), "--robot", ROBOT,
                                         "--duration", "60", "--no-multicast", "--connect", endpoint,
                                         "--listen", f"tcp/127.0.0.1:{free_port()}"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ))
    try:
        url = f"ws://127.0.0.1:{port}"

        async def connected() -> bool:
            try:
                async with websockets.connect(url, subprotocols=[PROTOCOL], open_timeout=2):
                    return True
            except (OSError, websockets.WebSocketException, asyncio.TimeoutError):
                return False

        assert wait_for(lambda: proc.poll() is None and asyncio.run(connected()), 60), proc.stderr.read() \
            if proc.poll() is not None else "the server did not come up"
        topics = {keys.data_key(ROBOT, s) for s in ("viz/markers", "viz/tf", "spline", "mesh")}
        channels, got = asyncio.run(receive(url, topics, per_topic=3))
        assert all(len(got[t]) >= 3 for t in topics), {t: len(v) for t, v in got.items()}
        assert channels[keys.data_key(ROBOT, "viz/tf")]["schemaName"] == msgs.TF_MESSAGE
    finally:
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    assert "Traceback" not in err, err
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["forwarded"] > 0 and summary["channels"] >= 4


def test_cli_refusals():
    from st_helpers import run_softtwin

    done = run_softtwin("view", "x.mcap", "--foxglove")
    assert done.returncode == 2 and "--live" in done.stderr
    done = run_softtwin("view", "--live", "--foxglove", "--serve")
    assert done.returncode == 2 and "--serve" in done.stderr
    done = run_softtwin("view", "--live", "--foxglove", "--port", "99999", "--no-multicast")
    assert done.returncode == 2 and "--port" in done.stderr
