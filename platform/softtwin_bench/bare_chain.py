"""The floor of the headset path: the Zenoh hops a deployment has, then one mosquitto QoS 0 hop with paho,
each process only forwarding bytes. `softtwin bench gateway` measures its real chain (ffnn, shape and
gateway processes) beside this one on the same broker in the same run, and prints the ratio.

Each relay is its own process, as the stages are: `relay` republishes every Zenoh sample it receives on
the next key; `mqtt` publishes each one to the broker (QoS 0) from the Zenoh callback, as the gateway
does after its JSON conversion. Payloads start with the sender's `time.time_ns()` (8 bytes, little
endian), so the measuring subscriber needs no parse.
"""

from __future__ import annotations

import argparse
import os
import struct
import subprocess
import sys
import threading
import time
from typing import Callable

import numpy as np
import paho.mqtt.client as mqtt

from softtwin.bus.session import BusConfig, open_session
from softtwin_bench.procs import BenchError, subscribed_client

STAMP = struct.Struct("<q")
KEYS = ("softtwin/bare/sensors/raw", "softtwin/bare/markers", "softtwin/bare/armature")
TOPIC = "bare/armature"


def _relay(args) -> None:
    session = open_session(BusConfig(listen=(args.listen,), connect=tuple(args.connect), multicast=False))
    if args.kind == "relay":
        pub = session.declare_publisher(args.to)
        sub = session.declare_subscriber(args.source, lambda s: pub.put(s.payload))
    else:
        client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=f"bare-{os.getpid()}")
        client.connect("127.0.0.1", int(args.to), keepalive=10)
        client.loop_start()
        sub = session.declare_subscriber(args.source, lambda s: client.publish(TOPIC, s.payload.to_bytes(), qos=0))
    print("ready", flush=True)
    sys.stdin.read()          # until the bench closes our stdin
    sub.undeclare()
    session.close()


class BareChain:
    """The relay processes: bench -> relay -> relay -> mqtt relay -> broker, on `endpoints` (4 listen
    endpoints: the bench's and one per relay)."""

    def __init__(self, endpoints: list[str], broker_port: int, timeout_s: float = 30.0) -> None:
        self.procs: list[subprocess.Popen] = []
        plan = [("relay", KEYS[0], KEYS[1]), ("relay", KEYS[1], KEYS[2]), ("mqtt", KEYS[2], str(broker_port))]
        try:
            for k, (kind, src, dst) in enumerate(plan):
                cmd = [sys.executable, "-m", "softtwin_bench.bare_chain", kind, endpoints[k + 1], src, dst,
                       *endpoints[:k + 1]]
                p = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True)
                self.procs.append(p)
                ready = threading.Event()
                threading.Thread(target=lambda p=p: p.stdout.readline() == "ready\n" and ready.set(),
                                 daemon=True).start()
                if not ready.wait(timeout_s):
                    raise BenchError(f"bare relay {kind} did not start: {p.poll()}")
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        for p in self.procs:
            try:
                p.stdin.close()
                p.wait(timeout=10)
            except (OSError, subprocess.TimeoutExpired):
                p.kill()
        self.procs = []


class StampSubscriber:
    """Receipt time - payload stamp of every MQTT message on `TOPIC`."""

    def __init__(self, port: int) -> None:
        self.latency_ns: list[int] = []
        self._lock = threading.Lock()
        self._client = subscribed_client(port, [(TOPIC, 0)], self._on_message, f"bare-sub-{os.getpid()}",
                                         "the bare chain's MQTT subscriber")

    def _on_message(self, _c, _u, msg) -> None:
        t = time.time_ns()
        with self._lock:
            self.latency_ns.append(t - STAMP.unpack_from(msg.payload)[0])

    def take(self) -> list[int]:
        with self._lock:
            out, self.latency_ns = self.latency_ns, []
        return out

    def close(self) -> None:
        self._client.loop_stop()
        self._client.disconnect()


def bare_chain_latency(session, broker_port: int, endpoints: list[str], rate_hz: float, seconds: float,
                       payload_bytes: int, pcts: Callable[[list[int]], dict], startup_timeout_s: float = 30.0) -> dict:
    """Sensor-sized payloads from `session` (listening on endpoints[0]) through the bare chain at `rate_hz`;
    latency stamp -> MQTT subscriber as `pcts` formats it, and how many arrived."""
    chain = BareChain(endpoints, broker_port)
    sub = StampSubscriber(broker_port)
    pub = session.declare_publisher(KEYS[0])
    pad = bytes(max(0, payload_bytes - STAMP.size))
    try:
        deadline = time.monotonic() + startup_timeout_s
        while not sub.take():
            if time.monotonic() > deadline:
                raise BenchError(f"nothing through the bare chain within {startup_timeout_s:.0f} s")
            pub.put(STAMP.pack(time.time_ns()) + pad)
            time.sleep(0.05)
        for _ in range(200):
            pub.put(STAMP.pack(time.time_ns()) + pad)
            time.sleep(0.003)
        time.sleep(0.5)
        sub.take()
        n = max(1, int(rate_hz * seconds))
        period = 1.0 / rate_hz
        t0 = time.perf_counter()
        for i in range(n):
            delay = t0 + i * period - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            pub.put(STAMP.pack(time.time_ns()) + pad)
        time.sleep(1.5)
        lat = sub.take()
    finally:
        pub.undeclare()
        sub.close()
        chain.close()
    return {"sent": n, "received": len(lat), **pcts(np.asarray(lat, dtype=np.int64))}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m softtwin_bench.bare_chain")
    p.add_argument("kind", choices=("relay", "mqtt"))
    p.add_argument("listen")
    p.add_argument("source", help="the Zenoh key to take")
    p.add_argument("to", help="relay: the key to republish on; mqtt: the broker's port")
    p.add_argument("connect", nargs="*")
    _relay(p.parse_args(argv))


if __name__ == "__main__":
    main()
