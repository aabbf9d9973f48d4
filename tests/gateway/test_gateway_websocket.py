"""`softtwin gateway --websocket PORT`: the same payloads as MQTT on ws://127.0.0.1:PORT/ws, the rig's
glb and the WebXR page over HTTP on the same port."""

from __future__ import annotations

import hashlib
import json
import re
import socket
import time
import urllib.request

import gw_broker
import numpy as np
import pytest
from gw_procs import ArmatureFeed, Collector, Proc, gateway_cmd, random_pose, wait_status
from websockets.sync.client import connect

from st_helpers import run_softtwin

pytestmark = [pytest.mark.e2e, pytest.mark.skipif(not gw_broker.available(), reason="mosquitto/openssl not installed")]


def test_websocket_frames_equal_the_mqtt_payloads(tmp_path):
    broker = gw_broker.Mosquitto(tmp_path, tls=False)
    broker.start()
    feed = ArmatureFeed()
    col = Collector(broker.port).start()
    gw = Proc(gateway_cmd(broker, "--websocket", "0", "--max-rate", "0", connect=feed.endpoint, robots=("ws1",)),
              "gateway")
    frames: list[dict] = []
    try:
        assert gw.wait_err("websocket ws://", timeout=60), gw.err[-5:]
        port = int(re.search(r"ws://127\.0\.0\.1:(\d+)/ws", "\n".join(gw.err)).group(1))
        wait_status(col, "ws1", "online", timeout=30)
        with connect(f"ws://127.0.0.1:{port}/ws", open_timeout=10) as ws:
            first = [json.loads(ws.recv(timeout=10)) for _ in range(2)]
            assert {f["topic"] for f in first} == {"softtwin/ws1/rig", "softtwin/ws1/status"}
            feed.wait_matched("ws1")
            rng = np.random.default_rng(11)
            for _ in range(10):
                feed.send("ws1", *random_pose(rng))
                time.sleep(0.03)
            deadline = time.monotonic() + 20
            while sum(f["topic"] == "softtwin/ws1/armature" for f in frames) < 10 and time.monotonic() < deadline:
                frames.append(json.loads(ws.recv(timeout=10)))
        rig = next(f["payload"] for f in first if f["topic"] == "softtwin/ws1/rig")
        glb = urllib.request.urlopen(f"http://127.0.0.1:{port}{rig['mesh']['path']}", timeout=10).read()
        assert glb[:4] == b"glTF" and hashlib.sha256(glb).hexdigest() == rig["mesh"]["sha256"]
        page = urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10).read()
        assert b"<html" in page.lower()
        assert col.wait_for(lambda m: sum(x.topic == "softtwin/ws1/armature" for x in m) >= 10, 20)
    finally:
        rc = gw.stop()
        col.stop()
        feed.close()
        broker.kill()
    assert rc == 0
    mqtt_by_seq = {d["header"]["seq"]: d for d in (json.loads(m.payload) for m in col.on("softtwin/ws1/armature"))}
    ws_poses = [f["payload"] for f in frames if f["topic"] == "softtwin/ws1/armature"]
    assert len(ws_poses) == 10
    assert all(p == mqtt_by_seq[p["header"]["seq"]] for p in ws_poses)
    assert gw.summary()["websocket"]["published"] >= 12


def test_websocket_port_taken_is_a_clear_error():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        r = run_softtwin("gateway", "--broker", "mqtt://127.0.0.1:1", "--websocket", str(port), "--rig-vertices",
                         "2000", "--no-multicast", timeout=60)
    assert r.returncode == 2 and "cannot listen" in r.stderr and "Traceback" not in r.stderr, r.stderr
