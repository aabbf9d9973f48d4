"""The gateway as a real process between real Zenoh and a real mosquitto (free loopback ports).

A `softtwin run` pipeline -> gateway -> broker -> paho (in this process) and `mosquitto_sub`: poses
arrive in order, parse, and equal the Zenoh armature after the coordinate conversion; a late
subscriber finds the retained rig; status online, offline after a clean stop, and the last-will
after SIGKILL. The binary format over MQTT 5.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
import time

import gw_broker
import numpy as np
import pytest
from gw_procs import PROFILE, ArmatureFeed, Collector, Proc, gateway_cmd, mosquitto_sub, random_pose, wait_status

from softtwin import keys
from softtwin.bus.ports import free_port
from softtwin.gateway.coords import unity_local_poses
from softtwin.gateway.formats import parse_binary
from softtwin.msgs import ARMATURE_POSE, STAGE_DIAGNOSTICS, stamp_to_ns

pytestmark = [pytest.mark.e2e, pytest.mark.skipif(not gw_broker.available(), reason="mosquitto/openssl not installed")]


@pytest.fixture
def broker(tmp_path):
    b = gw_broker.Mosquitto(tmp_path, tls=False)
    b.start()
    yield b
    b.kill()


@pytest.fixture
def feed():
    f = ArmatureFeed()
    yield f
    f.close()


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    from softtwin.pipeline.model_setup import ensure_model
    path, _ = ensure_model(PROFILE, tmp_path_factory.mktemp("gw-model") / "m.onnx", n=300, say=lambda m: None)
    return path


def _expected(msg: dict) -> tuple[np.ndarray, np.ndarray]:
    return unity_local_poses(msg["positions_mm"], msg["orientations_xyzw"], msg["parent_indices"],
                             bool(msg["relative_to_parent"]))


def _pose_arrays(doc: dict) -> tuple[np.ndarray, np.ndarray]:
    p = np.array([[d["position"][k] for k in "xyz"] for d in doc["poses"]])
    q = np.array([[d["orientation"][k] for k in "xyzw"] for d in doc["poses"]])
    return p, q


def _stamp_ns(doc: dict) -> int:
    return doc["header"]["stamp"]["secs"] * 1_000_000_000 + doc["header"]["stamp"]["nsecs"]


def test_pipeline_to_paho_and_mosquitto_sub_in_order_and_converted(broker, feed, model, tmp_path):
    robot = f"gwp{os.getpid() % 100000}"
    zenoh_arm: dict[int, dict] = {}
    lock = threading.Lock()

    def on_arm(sample):
        msg = feed.registry.decode(ARMATURE_POSE, sample.payload.to_bytes())
        with lock:
            zenoh_arm[stamp_to_ns(msg["header"]["stamp"])] = msg

    diags: list[dict] = []
    sub_arm = feed.session.declare_subscriber(keys.data_key(robot, "armature"), on_arm)
    sub_diag = feed.session.declare_subscriber(
        keys.diag_key(robot, "gateway"),
        lambda s: diags.append(feed.registry.decode(STAGE_DIAGNOSTICS, s.payload.to_bytes())))
    col = Collector(broker.port).start()
    sub_out = tmp_path / "sub.txt"
    msub = mosquitto_sub(broker.port, sub_out)
    run_listen = f"tcp/127.0.0.1:{free_port()}"
    run = Proc([sys.executable, "-m", "softtwin", "run", "--robot", robot, "--model", str(model), "--rate", "30",
                "--camera-fps", "0", "--mesh-vertices", "2000", "--no-multicast", "--connect", feed.endpoint,
                "--listen", run_listen], "run")
    gw = Proc(gateway_cmd(broker, "--connect", run_listen, connect=feed.endpoint, robots=(robot,)), "gateway")
    try:
        topic = f"softtwin/{robot}/armature"
        assert col.wait_for(lambda m: sum(x.topic == topic for x in m) >= 40, 90), \
            f"too few poses over MQTT; gateway: {gw.err[-5:]}, run: {run.err[-5:]}"
        late = Collector(broker.port).start()
        assert late.wait_for(lambda m: {f"softtwin/{robot}/rig", f"softtwin/{robot}/status"} <= {x.topic for x in m},
                             10)
        rig = late.on(f"softtwin/{robot}/rig")[0]
        status = late.on(f"softtwin/{robot}/status")
        late.stop()
        time.sleep(1.2)  # one diagnostics period
    finally:
        run.stop()
        rc = gw.stop()
        time.sleep(0.3)
        msub.send_signal(signal.SIGINT)
        msub.wait(timeout=10)
        sub_arm.undeclare()
        sub_diag.undeclare()
    assert rc == 0, gw.err[-10:]
    # retained rig for the late subscriber, with the profile's bones and the glb reference
    assert rig.retain, "the rig reached the late subscriber but not as a retained message"
    rig_doc = json.loads(rig.payload)
    assert rig_doc["name"] == PROFILE.bone_names and rig_doc["parent"] == PROFILE.parent_indices
    assert rig_doc["mesh"]["path"] == f"/rig/{robot}.glb" and len(rig_doc["mesh"]["sha256"]) == 64
    assert status and status[0].retain and json.loads(status[0].payload)["state"] == "online"
    # every pose (paho): in order, parsing, equal to the Zenoh armature of the same stamp after conversion
    got = [json.loads(m.payload) for m in col.on(topic)]
    seqs = [d["header"]["seq"] for d in got]
    stamps = [_stamp_ns(d) for d in got]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
    matched = 0
    for doc, t in zip(got, stamps):
        with lock:
            msg = zenoh_arm.get(t)
        assert msg is not None, f"MQTT pose with stamp {t} has no Zenoh armature"
        p, q = _pose_arrays(doc)
        ep, eq = _expected(msg)
        assert doc["name"] == list(msg["bone_names"]) and doc["header"]["frame_id"] == f"{robot}/base"
        np.testing.assert_allclose(p, ep, atol=2e-7)
        np.testing.assert_allclose(q, eq, atol=2e-7)
        matched += 1
    assert matched >= 40
    # mosquitto_sub saw the same payloads, complete JSON on every line
    lines = [ln for ln in sub_out.read_text().splitlines() if ln.startswith(topic + " ")]
    sub_docs = [json.loads(ln[len(topic) + 1:]) for ln in lines]
    assert len(sub_docs) >= 40
    by_seq = {d["header"]["seq"]: d for d in got}
    common = [d for d in sub_docs if d["header"]["seq"] in by_seq]
    assert len(common) >= 30 and all(d == by_seq[d["header"]["seq"]] for d in common)
    assert [d["header"]["seq"] for d in sub_docs] == sorted(d["header"]["seq"] for d in sub_docs)
    # offline after the clean stop (retained), the exit summary and the diagnostics on the bus
    wait_status(col, robot, "offline")
    summary = gw.summary()["robots"][robot]
    assert summary["sent"] >= len(got) and summary["undecodable"] == summary["invalid_pose"] == 0
    assert diags and diags[-1]["stage"] == "gateway" and diags[-1]["out_count"] >= 40
    col.stop()


def test_sigkill_leaves_the_last_will_offline_for_each_robot(broker, feed):
    robots = ("w1", "w2")
    col = Collector(broker.port).start()
    gw = Proc(gateway_cmd(broker, connect=feed.endpoint, robots=robots), "gateway")
    try:
        for r in robots:
            wait_status(col, r, "online", timeout=30)
        t_kill = time.time_ns()
        gw.stop(signal.SIGKILL)
        for r in robots:
            will = wait_status(col, r, "offline", after=t_kill)
            assert json.loads(will.payload)["stamp_ns"] < t_kill  # prepared at start: the will, not a goodbye
        late = Collector(broker.port).start()
        assert late.wait_for(lambda m: sum(x.topic.endswith("/status") for x in m) >= 2, 10)
        assert all(x.retain and json.loads(x.payload)["state"] == "offline" for x in late.on("softtwin/w1/status"))
        late.stop()
    finally:
        gw.stop()
        col.stop()


def test_binary_format_over_mqtt5(broker, feed):
    col = Collector(broker.port, topics="softtwin/b1/#").start()
    gw = Proc(gateway_cmd(broker, "--format", "binary", "--mqtt-version", "5", "--max-rate", "0",
                          connect=feed.endpoint, robots=("b1",)), "gateway")
    try:
        wait_status(col, "b1", "online", timeout=30)
        feed.wait_matched("b1")
        rng = np.random.default_rng(3)
        for _ in range(20):
            feed.send("b1", *random_pose(rng))
            time.sleep(0.01)
        assert col.wait_for(lambda m: sum(x.topic == "softtwin/b1/armature/bin" for x in m) >= 20, 20), \
            f"binary poses missing: {gw.err[-5:]}"
    finally:
        gw.stop()
        col.stop()
    assert not col.on("softtwin/b1/armature"), "JSON armature sent in binary mode"
    sent = {t: (p, q) for t, p, q in feed.sent["b1"]}
    poses = [parse_binary(m.payload) for m in col.on("softtwin/b1/armature/bin")]
    assert [b.seq for b in poses] == list(range(len(poses)))
    for b in poses:
        p, q = sent[b.stamp_ns]
        ep, eq = unity_local_poses(p, q, PROFILE.parent_indices, False)
        np.testing.assert_allclose(b.positions_m, ep, atol=1e-6)
        np.testing.assert_allclose(b.quaternions, eq, atol=1e-6)
