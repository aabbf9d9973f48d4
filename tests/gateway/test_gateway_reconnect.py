"""The broker killed and restarted on the same port mid-stream: the gateway reconnects, resumes with
recent poses only (no backlog from the outage), and never exits."""

from __future__ import annotations

import json
import threading
import time

import gw_broker
import numpy as np
import pytest
from gw_procs import ArmatureFeed, Collector, Proc, gateway_cmd, random_pose, wait_status

pytestmark = [pytest.mark.e2e, pytest.mark.skipif(not gw_broker.available(), reason="mosquitto/openssl not installed")]
ROBOT = "rc1"


def _stamp_ns(payload: bytes) -> int:
    h = json.loads(payload)["header"]
    return h["stamp"]["secs"] * 1_000_000_000 + h["stamp"]["nsecs"]


def test_broker_restart_mid_stream(tmp_path):
    broker = gw_broker.Mosquitto(tmp_path, tls=False)
    broker.start()
    feed = ArmatureFeed()
    col = Collector(broker.port).start()
    gw = Proc(gateway_cmd(broker, connect=feed.endpoint, robots=(ROBOT,)), "gateway")
    stop = threading.Event()
    rng = np.random.default_rng(4)

    def stream():  # 100 Hz for the whole test, through the outage
        while not stop.is_set():
            feed.send(ROBOT, *random_pose(rng))
            time.sleep(0.01)

    feeder = threading.Thread(target=stream, daemon=True)
    topic = f"softtwin/{ROBOT}/armature"
    try:
        wait_status(col, ROBOT, "online", timeout=30)
        feed.wait_matched(ROBOT)
        feeder.start()
        assert col.wait_for(lambda m: sum(x.topic == topic for x in m) >= 20, 20)
        broker.kill()
        t_down = time.time_ns()
        time.sleep(1.5)
        broker.start()
        t_up = time.time_ns()
        status = wait_status(col, ROBOT, "online", timeout=30, after=t_up)
        reconnect_s = (status.t_ns - t_up) / 1e9
        print(f"gateway back {reconnect_s * 1e3:.0f} ms after the broker (measured here, not a threshold)")
        assert not status.retain, "precondition: the test's subscriber must be back before the gateway"
        assert col.wait_for(lambda m: sum(x.topic == topic and x.t_ns > t_up for x in m) >= 20, 20), \
            "poses did not resume after the broker's return"
        assert gw.p.poll() is None, "the gateway exited: " + "\n".join(gw.err[-10:])
    finally:
        stop.set()
        if feeder.is_alive():
            feeder.join(timeout=5)
        rc = gw.stop()
        col.stop()
        feed.close()
        broker.kill()
    assert rc == 0
    after = [m for m in col.on(topic) if m.t_ns > t_up]
    first_stamp = _stamp_ns(after[0].payload)
    assert first_stamp > t_up, (f"the first pose after the return is from {(t_up - first_stamp) / 1e6:.0f} ms "
                                f"before it: a backlog")
    assert not any(t_down < _stamp_ns(m.payload) < t_up for m in after), "poses of the outage were delivered"
    seqs = [json.loads(m.payload)["header"]["seq"] for m in col.on(topic)]
    assert seqs == sorted(seqs)
    mqtt = gw.summary()["robots"][ROBOT]["mqtt"]
    assert mqtt["connection_losses"] >= 1 and mqtt["connects"] >= 2
    assert mqtt["dropped_disconnected"] > 0, "poses of the outage were not counted as dropped"
    assert any("lost the broker" in ln for ln in gw.err) and not any("Traceback" in ln for ln in gw.err)
