"""Hostile input on the Zenoh side, and garbage on the command line.

Undecodable payloads, NaN or inf in a pose, a wrong bone count, invalid and unknown robot ids:
counted (exit summary, `softtwin/<robot>/diag/gateway`, `softtwin/@status/gateway`), never forwarded.
"""

from __future__ import annotations

import json
import sys
import time

import gw_broker
import numpy as np
import pytest
from gw_procs import PROFILE, ArmatureFeed, Collector, Proc, gateway_cmd, random_pose, wait_status

from softtwin import keys
from softtwin.bus.ports import free_port
from softtwin.msgs import STAGE_DIAGNOSTICS, header
from st_helpers import run_softtwin

pytestmark = pytest.mark.skipif(not gw_broker.available(), reason="mosquitto/openssl not installed")


@pytest.fixture
def broker(tmp_path):
    b = gw_broker.Mosquitto(tmp_path, tls=False)
    b.start()
    yield b
    b.kill()


def _armature(p, q, names=None, parents=None) -> dict:
    """An ArmaturePose dict as the shape stage writes it, with whatever numbers and sizes given."""
    return {"header": header(time.time_ns(), "base"), "bone_names": names or PROFILE.bone_names,
            "parent_indices": parents or PROFILE.parent_indices, "relative_to_parent": False,
            "positions_mm": np.asarray(p, dtype=float).reshape(-1),
            "orientations_xyzw": np.asarray(q, dtype=float).reshape(-1),
            "parameter_names": [], "parameters": np.zeros(0), "free_parameter_indices": np.zeros(0, dtype=np.uint32)}


@pytest.mark.e2e
def test_hostile_armature_samples_are_counted_not_forwarded(broker):
    feed = ArmatureFeed()
    col = Collector(broker.port).start()
    gw = Proc(gateway_cmd(broker, "--max-rate", "0", connect=feed.endpoint, robots=()), "gateway")  # every robot
    status_docs: list[dict] = []
    diags: list[dict] = []
    st_sub = feed.session.declare_subscriber(keys.status_key("gateway"),
                                             lambda s: status_docs.append(json.loads(s.payload.to_bytes())))
    dg_sub = feed.session.declare_subscriber(
        keys.diag_key("h1", "gateway"),
        lambda s: diags.append(feed.registry.decode(STAGE_DIAGNOSTICS, s.payload.to_bytes())))
    rng = np.random.default_rng(8)
    try:
        assert gw.wait_err("Ctrl-C to stop", timeout=60)
        feed.wait_matched("h1")
        pub = feed.publisher("h1")
        feed.send("h1", *random_pose(rng))  # a robot seen first: its MQTT connection starts (this pose is dropped)
        wait_status(col, "h1", "online", timeout=30)
        valid = [feed.send("h1", *random_pose(rng))]
        pub.put_encoded(b"\x00\x01garbage that is no CDR")
        pub.put_encoded(b"")
        p, q = random_pose(rng)
        p[2, 1] = float("nan")
        pub.put(_armature(p, q))
        p, q = random_pose(rng)
        q[0, 3] = float("inf")
        pub.put(_armature(p, q))
        p, q = random_pose(rng)
        pub.put(_armature(p[:3], q[:3], names=PROFILE.bone_names[:3], parents=PROFILE.parent_indices[:3]))
        p, q = random_pose(rng)
        pub.put(_armature(p, q * 3.0))  # not unit quaternions
        for bad_key in ("softtwin/Bad_Robot/armature", "softtwin/" + "r" * 70 + "/armature"):
            feed.put_raw(bad_key, feed.registry.encode("softtwin_msgs/msg/ArmaturePose", _armature(*random_pose(rng))))
        time.sleep(0.3)
        valid.append(feed.send("h1", *random_pose(rng)))
        topic = "softtwin/h1/armature"
        assert col.wait_for(lambda m: sum(x.topic == topic for x in m) >= 2, 20)
        time.sleep(1.5)  # a diagnostics period
    finally:
        rc = gw.stop()
        st_sub.undeclare()
        dg_sub.undeclare()
        col.stop()
        feed.close()
    assert rc == 0 and not any("Traceback" in ln for ln in gw.err), gw.err[-10:]
    got = [json.loads(m.payload) for m in col.on(topic)]
    stamps = [d["header"]["stamp"]["secs"] * 1_000_000_000 + d["header"]["stamp"]["nsecs"] for d in got]
    assert stamps == valid, "something other than the two valid poses was forwarded"
    assert {m.topic.split("/")[1] for m in col.messages} == {"h1"}, "an invalid robot id reached MQTT"
    s = gw.summary()
    assert s["invalid_robot_id"] == 2 and ("Bad_Robot" in s["last_invalid_key"] or "rrrr" in s["last_invalid_key"])
    h1 = s["robots"]["h1"]
    assert (h1["in"], h1["sent"], h1["undecodable"], h1["invalid_pose"]) == (9, 2, 2, 4), h1
    assert h1["mqtt"]["dropped_disconnected"] == 1
    assert list(s["robots"]) == ["h1"]
    assert status_docs and status_docs[-1]["invalid_robot_id"] == 2
    assert diags and diags[-1]["decode_error_count"] == 2 and diags[-1]["step_error_count"] == 4


@pytest.mark.e2e
def test_unknown_robot_is_counted_when_robots_are_given(broker):
    feed = ArmatureFeed()
    col = Collector(broker.port).start()
    gw = Proc(gateway_cmd(broker, connect=feed.endpoint, robots=("k1",)), "gateway")
    rng = np.random.default_rng(9)
    try:
        wait_status(col, "k1", "online", timeout=30)
        feed.wait_matched("k1")
        for _ in range(3):
            feed.send("stranger", *random_pose(rng))
        feed.send("k1", *random_pose(rng))
        assert col.wait_for(lambda m: any(x.topic == "softtwin/k1/armature" for x in m), 20)
        time.sleep(0.3)
    finally:
        gw.stop()
        col.stop()
        feed.close()
    assert not any("stranger" in m.topic for m in col.messages)
    s = gw.summary()
    assert s["unknown_robot"] == 3 and list(s["robots"]) == ["k1"]


@pytest.mark.parametrize("args, message", [
    (["--broker", "http://x"], "mqtt://HOST:PORT"),
    (["--broker", "mqtt://127.0.0.1:99999"], "port"),
    (["--broker", "mqtt://h:1", "--username", "u", "--password-file", "/nonexistent/pass"], "cannot read the password"),
    (["--broker", "mqtt://h:1", "--password-file", __file__], "needs --username"),
    (["--broker", "mqtt://h:1", "--tls", "--cafile", "/nonexistent/ca.crt"], "does not exist"),
    (["--broker", "mqtt://h:1", "--cafile", __file__], "needs --tls"),
    (["--broker", "mqtt://h:1", "--robot", "BAD/../id"], "invalid robot id"),
    (["--broker", "mqtt://h:1", "--max-rate", "-5"], "max-rate"),
    (["--broker", "mqtt://h:1", "--profile", "/nonexistent.toml"], "nonexistent"),
    (["--broker", "mqtt://h:1", "--cpu-dma-latency", "-3"], "--cpu-dma-latency must be 0..2000000000 us, got -3"),
])
def test_bad_command_lines_fail_with_a_clear_message(args, message):
    r = run_softtwin("gateway", *args, "--no-multicast", timeout=60)
    assert r.returncode == 2, r.stderr
    assert message in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_an_empty_password_file_is_refused(tmp_path):
    empty = tmp_path / "empty.pass"
    empty.write_text("")
    r = run_softtwin("gateway", "--broker", "mqtt://h:1", "--username", "u", "--password-file", str(empty),
                     "--no-multicast", timeout=60)
    assert r.returncode == 2 and "is empty" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.e2e
def test_no_broker_at_all_the_gateway_runs_counts_and_stops(tmp_path):
    """Nothing listens on the port: poses are dropped and counted, the gateway keeps trying and stops cleanly."""
    feed = ArmatureFeed()
    dead = f"mqtt://127.0.0.1:{free_port()}"
    gw = Proc([sys.executable, "-m", "softtwin", "gateway", "--broker", dead, "--robot", "n1", "--rig-vertices",
               "2000", "--no-multicast", "--connect", feed.endpoint, "--listen", f"tcp/127.0.0.1:{free_port()}"],
              "gateway")
    rng = np.random.default_rng(10)
    try:
        feed.wait_matched("n1")
        for _ in range(10):
            feed.send("n1", *random_pose(rng))
            time.sleep(0.02)
        time.sleep(0.5)
        assert gw.p.poll() is None
    finally:
        rc = gw.stop()
        feed.close()
    assert rc == 0 and not any("Traceback" in ln for ln in gw.err)
    assert any("cannot reach the broker" in ln for ln in gw.err), gw.err[-5:]
    n1 = gw.summary()["robots"]["n1"]
    assert n1["sent"] == 0 and n1["mqtt"]["dropped_disconnected"] >= 1 and n1["mqtt"]["connected"] is False
