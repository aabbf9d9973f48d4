"""Password file, TLS listener and the headset ACL of the documented broker config (gw_broker.py).

The gateway connects with credentials over TLS (test CA generated here); a client without
credentials, with a wrong password, or without the CA is refused; a headset user reads softtwin/#
but cannot publish into it; a gateway with a wrong password keeps running, says why, and stops cleanly.
"""

from __future__ import annotations

import json
import ssl
import time

import gw_broker
import numpy as np
import paho.mqtt.client as mqtt
import pytest
from gw_procs import ArmatureFeed, Collector, Proc, gateway_cmd, random_pose, wait_status

pytestmark = [pytest.mark.e2e, pytest.mark.skipif(not gw_broker.available(), reason="mosquitto/openssl not installed")]


@pytest.fixture(scope="module")
def broker(tmp_path_factory):
    b = gw_broker.Mosquitto(tmp_path_factory.mktemp("tls-broker"), tls=True)
    b.start()
    yield b
    b.kill()


def _connect_result(port: int, user: str | None, password: str | None, version=mqtt.MQTTv311, tls_ca=None,
                    timeout: float = 10.0):
    """The CONNACK reason code of a fresh client (None when none came)."""
    result = {}
    c = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=f"probe-{time.monotonic_ns()}", protocol=version)
    if user is not None:
        c.username_pw_set(user, password)
    if tls_ca is not None:
        c.tls_set(ca_certs=str(tls_ca))
    c.on_connect = lambda _c, _u, _f, rc, _p: result.setdefault("rc", rc)
    c.connect("127.0.0.1", port, keepalive=10)
    deadline = time.monotonic() + timeout
    while "rc" not in result and time.monotonic() < deadline:
        c.loop(0.05)
    c.disconnect()
    return result.get("rc")


def test_clients_without_valid_credentials_are_refused(broker):
    ok = _connect_result(broker.port, "headset", gw_broker.USERS["headset"])
    assert ok is not None and not ok.is_failure
    for user, password in ((None, None), ("headset", "wrong"), ("nobody", "x")):
        rc = _connect_result(broker.port, user, password)
        assert rc is not None and rc.is_failure, f"{user}/{password} was let in"
    rc5 = _connect_result(broker.port, None, None, version=mqtt.MQTTv5)
    assert rc5 is not None and rc5.is_failure
    # TLS: with the test CA it works, without it the certificate does not verify
    ok_tls = _connect_result(broker.tls_port, "headset", gw_broker.USERS["headset"], tls_ca=broker.certs["ca.crt"])
    assert ok_tls is not None and not ok_tls.is_failure
    c = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id="probe-no-ca")
    c.tls_set()  # the system's CAs only
    with pytest.raises(ssl.SSLError):
        c.connect("127.0.0.1", broker.tls_port, keepalive=10)


def test_gateway_over_tls_with_credentials_and_headsets_read_only(broker):
    feed = ArmatureFeed()
    reader = Collector(broker.port).start()  # headset user on the plain listener
    gw = Proc(gateway_cmd(broker, "--tls", "--cafile", str(broker.certs["ca.crt"]), "--mqtt-version", "5",
                          connect=feed.endpoint, robots=("t1",), url=f"mqtt://127.0.0.1:{broker.tls_port}"), "gateway")
    try:
        wait_status(reader, "t1", "online", timeout=30)
        feed.wait_matched("t1")
        rng = np.random.default_rng(6)
        for _ in range(5):
            feed.send("t1", *random_pose(rng))
            time.sleep(0.02)
        assert reader.wait_for(lambda m: any(x.topic == "softtwin/t1/armature" for x in m), 20)
        # a headset (MQTT 5, QoS 1) publishing into softtwin/#: refused by the ACL, and nobody gets it
        acks = {}
        hs = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id="headset-writer", protocol=mqtt.MQTTv5)
        hs.username_pw_set("headset", gw_broker.USERS["headset"])
        hs.on_publish = lambda _c, _u, mid, rc, _p: acks.setdefault(mid, rc)
        hs.connect("127.0.0.1", broker.port, keepalive=10)
        hs.loop_start()
        fake = json.dumps({"fake": True}).encode()
        info = hs.publish("softtwin/t1/armature", fake, qos=1)
        info.wait_for_publish(10)
        hs.publish("softtwin/t1/status", fake, qos=0, retain=True).wait_for_publish(10)
        time.sleep(0.5)
        hs.disconnect()
        hs.loop_stop()
        assert acks.get(info.mid) is not None and acks[info.mid].is_failure, f"PUBACK {acks}"
        assert "authori" in str(acks[info.mid]).lower()
        assert not any(m.payload == fake for m in reader.messages)
        late = Collector(broker.port).start()
        late.wait_for(lambda m: any(x.topic == "softtwin/t1/status" for x in m), 5)
        assert all(m.payload != fake for m in late.messages), "the headset overwrote a retained status"
        late.stop()
    finally:
        rc = gw.stop()
        reader.stop()
        feed.close()
    assert rc == 0
    assert gw.summary()["robots"]["t1"]["mqtt"]["connects"] == 1


def test_gateway_with_a_wrong_password_keeps_running_and_says_why(broker, tmp_path):
    feed = ArmatureFeed()
    wrong = tmp_path / "wrong.pass"
    wrong.write_text("not-the-password\n")
    cmd = gateway_cmd(broker, connect=feed.endpoint, robots=("t2",), user="")
    gw = Proc([*cmd, "--username", "gateway", "--password-file", str(wrong)], "gateway")
    try:
        assert gw.wait_err("refused the connection", timeout=30), gw.err[-5:]
        assert gw.p.poll() is None
    finally:
        rc = gw.stop()
        feed.close()
    assert rc == 0
    assert not any("Traceback" in ln for ln in gw.err)
    assert gw.summary()["robots"]["t2"]["mqtt"]["connected"] is False
