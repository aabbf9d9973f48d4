"""The MQTT link writes QoS 0 PUBLISH packets itself: the bytes follow MQTT 3.1.1, a real mosquitto
delivers them intact (every remaining-length size), and a socket that stops draining loses the link
instead of interleaving a half-written packet with the next."""

from __future__ import annotations

import socket
import time

import pytest

import gw_broker
from gw_procs import Collector
from softtwin.gateway import mqtt_link
from softtwin.gateway.mqtt_link import MqttConfig, MqttLink, publish_packet


def _parse(packet: bytes) -> tuple[int, bytes, bytes]:
    """(first byte, topic, payload) of a PUBLISH, checking the remaining length against the bytes."""
    n, shift, i = 0, 0, 1
    while True:
        byte = packet[i]
        n |= (byte & 0x7F) << shift
        i += 1
        if not byte & 0x80:
            break
        shift += 7
    assert i - 1 <= 4 and len(packet) - i == n
    tlen = int.from_bytes(packet[i:i + 2], "big")
    return packet[0], packet[i + 2:i + 2 + tlen], packet[i + 2 + tlen:]


@pytest.mark.parametrize("size", [0, 1, 105, 106, 16_361, 16_362, 2_097_129, 2_097_130])
def test_publish_packet_follows_mqtt_311(size):
    # remaining length 22 + size: both sides of the 1/2, 2/3 and 3/4-byte varint boundaries
    payload = bytes(range(256)) * (size // 256) + bytes(size % 256)
    for retain in (False, True):
        first, topic, body = _parse(publish_packet(b"softtwin/r1/armature", payload, retain))
        assert first == (0x31 if retain else 0x30) and topic == b"softtwin/r1/armature" and body == payload


@pytest.mark.e2e
@pytest.mark.skipif(not gw_broker.available(), reason="mosquitto/openssl not installed")
def test_mosquitto_delivers_what_the_link_writes(tmp_path):
    broker = gw_broker.Mosquitto(tmp_path, tls=False)
    broker.start()
    col = Collector(broker.port).start()
    link = MqttLink(MqttConfig("127.0.0.1", broker.port, username="gateway", password=gw_broker.USERS["gateway"]),
                    "test-link")
    try:
        link.start()
        assert link.wait_connected(10)
        payloads = [b"", b"x", bytes(range(200)), b"y" * 20_000, b"z" * 300_000]
        for k, p in enumerate(payloads):
            assert link.publish(f"softtwin/l{k}/armature", p)
        assert col.wait_for(lambda m: len(m) >= len(payloads), 20)
        assert [(m.topic, m.payload) for m in col.messages] == \
            [(f"softtwin/l{k}/armature", p) for k, p in enumerate(payloads)]
        assert link.counters()["published"] == len(payloads)
    finally:
        link.close()
        col.stop()
        broker.kill()


def test_a_socket_that_stops_draining_loses_the_link(monkeypatch):
    monkeypatch.setattr(mqtt_link, "STALL_S", 0.3)
    link = MqttLink(MqttConfig("127.0.0.1", 1883), "test-stall")
    a, b = socket.socketpair()
    a.setblocking(False)
    try:
        big = b"p" * (1 << 22)  # more than both socket buffers hold
        sent = a.send(big)
        t0 = time.monotonic()
        assert not link._write_rest(a, memoryview(big)[sent:])
        assert 0.25 < time.monotonic() - t0 < 3.0
        assert "stopped reading" in link.counters()["last_error"]
        with pytest.raises(OSError):
            a.send(b"more")  # shut down: paho sees the loss and reconnects
    finally:
        a.close()
        b.close()
