"""Gateway test helpers: the gateway as a real process, a Zenoh publisher of real ArmaturePose
messages, and paho subscribers that keep everything they receive."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import paho.mqtt.client as mqtt

from softtwin import keys
from softtwin.bus.ports import free_port
from softtwin.bus.publisher import StreamPublisher
from softtwin.bus.session import BusConfig, open_session
from softtwin.msgs import ARMATURE_POSE, SchemaRegistry, header
from softtwin.profiles import load_profile
from softtwin.shape.stage import armature_message

PROFILE = load_profile("bellows-finger")


class Proc:
    """A child process whose stdout/stderr lines are collected as they come."""

    def __init__(self, cmd: list[str], name: str) -> None:
        self.name = name
        self.out: list[str] = []
        self.err: list[str] = []
        self._cv = threading.Condition()
        self.p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ))
        for stream, lines in ((self.p.stdout, self.out), (self.p.stderr, self.err)):
            threading.Thread(target=self._pump, args=(stream, lines), daemon=True).start()

    def _pump(self, stream, lines: list[str]) -> None:
        for line in stream:
            with self._cv:
                lines.append(line.rstrip("\n"))
                self._cv.notify_all()

    def wait_err(self, contains: str, timeout: float = 60.0) -> bool:
        with self._cv:
            return self._cv.wait_for(lambda: any(contains in ln for ln in self.err) or self.p.poll() is not None,
                                     timeout) and any(contains in ln for ln in self.err)

    def stop(self, sig: int = signal.SIGINT, timeout: float = 20.0) -> int:
        if self.p.poll() is None:
            self.p.send_signal(sig)
        try:
            rc = self.p.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.p.kill()
            rc = self.p.wait()
        time.sleep(0.1)  # the pump threads read the last lines
        return rc

    def summary(self) -> dict:
        for line in reversed(self.out):
            if line.startswith("{"):
                return json.loads(line)
        raise AssertionError(f"{self.name}: no JSON summary on stdout; stderr:\n" + "\n".join(self.err[-20:]))


def gateway_cmd(broker, *extra: str, connect: str, robots: tuple[str, ...] = ("f1",),
                user: str = "gateway", url: str | None = None) -> list[str]:
    cmd = [sys.executable, "-m", "softtwin", "gateway", "--broker", url or broker.url, "--no-multicast",
           "--connect", connect, "--listen", f"tcp/127.0.0.1:{free_port()}", "--rig-vertices", "2000"]
    if user:
        cmd += ["--username", user, "--password-file", str(broker.pass_file(user))]
    for r in robots:
        cmd += ["--robot", r]
    return cmd + list(extra)


def random_pose(rng: np.random.Generator, profile=PROFILE) -> tuple[np.ndarray, np.ndarray]:
    n = len(profile.bone_names)
    p = rng.normal(scale=20.0, size=(n, 3))
    q = rng.normal(size=(n, 4))
    return p, q / np.linalg.norm(q, axis=1, keepdims=True)


class ArmatureFeed:
    """A Zenoh session listening on a free port, publishing real ArmaturePose messages."""

    def __init__(self) -> None:
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.session = open_session(BusConfig(listen=(self.endpoint,), multicast=False))
        self.registry = SchemaRegistry.default()
        self._pubs: dict[str, StreamPublisher] = {}
        self.sent: dict[str, list[tuple[int, np.ndarray, np.ndarray]]] = {}
        self._last = 0

    def publisher(self, robot: str) -> StreamPublisher:
        if robot not in self._pubs:
            self._pubs[robot] = StreamPublisher(self.session, keys.data_key(robot, "armature"), ARMATURE_POSE,
                                                self.registry)
        return self._pubs[robot]

    def wait_matched(self, robot: str, timeout: float = 30.0) -> None:
        pub = self.publisher(robot)
        deadline = time.monotonic() + timeout
        while not pub.matched:
            assert time.monotonic() < deadline, "the gateway never subscribed to the armature"
            time.sleep(0.02)

    def stamp(self) -> int:
        t = max(time.time_ns(), self._last + 1)
        self._last = t
        return t

    def send(self, robot: str, p: np.ndarray, q: np.ndarray) -> int:
        t = self.stamp()
        self.publisher(robot).put(armature_message(header(t, "base"), PROFILE, p, q))
        self.sent.setdefault(robot, []).append((t, p, q))
        return t

    def put_raw(self, key: str, payload: bytes) -> None:
        self.session.put(key, payload)

    def close(self) -> None:
        for pub in self._pubs.values():
            pub.close()
        self.session.close()


@dataclass
class Received:
    topic: str
    payload: bytes
    retain: bool
    t_ns: int


@dataclass
class Collector:
    """A paho subscriber (headset user by default) that keeps every message with its retain flag."""

    port: int
    user: str | None = "headset"
    password: str | None = None
    topics: str = "softtwin/#"
    version: int = mqtt.MQTTv311
    messages: list[Received] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._cv = threading.Condition()
        self.subscribed = threading.Event()
        self.connect_rc = None
        self.client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=f"test-{id(self)}", protocol=self.version)
        if self.user:
            from gw_broker import USERS
            self.client.username_pw_set(self.user, self.password or USERS[self.user])
        self.client.reconnect_delay_set(0.02, 0.05)
        self.client.on_connect = self._on_connect
        self.client.on_subscribe = lambda *_a: self.subscribed.set()
        self.client.on_message = self._on_message

    def _on_connect(self, client, _u, _f, rc, _p) -> None:
        self.connect_rc = rc
        if not rc.is_failure:
            client.subscribe(self.topics, qos=1)

    def _on_message(self, _c, _u, msg) -> None:
        with self._cv:
            self.messages.append(Received(msg.topic, bytes(msg.payload), bool(msg.retain), time.time_ns()))
            self._cv.notify_all()

    def start(self, wait: bool = True) -> "Collector":
        self.client.connect_async("127.0.0.1", self.port, keepalive=10)
        self.client.loop_start()
        if wait:
            assert self.subscribed.wait(10), f"subscriber not subscribed (connect rc {self.connect_rc})"
        return self

    def wait_for(self, pred, timeout: float = 20.0) -> bool:
        with self._cv:
            return self._cv.wait_for(lambda: pred(self.messages), timeout)

    def on(self, topic: str) -> list[Received]:
        with self._cv:
            return [m for m in self.messages if m.topic == topic]

    def stop(self) -> None:
        self.client.disconnect()
        self.client.loop_stop()


def wait_status(col: Collector, robot: str, state: str, timeout: float = 20.0, after: int = 0) -> Received:
    topic = f"softtwin/{robot}/status"

    def hit(msgs):
        return any(m.topic == topic and m.t_ns >= after and json.loads(m.payload)["state"] == state for m in msgs)
    assert col.wait_for(hit, timeout), f"no status {state} for {robot}: {[m.payload for m in col.on(topic)]}"
    return next(m for m in col.on(topic) if m.t_ns >= after and json.loads(m.payload)["state"] == state)


def mosquitto_sub(port: int, out: Path, count: int | None = None,
                  topic: str = "softtwin/+/armature") -> subprocess.Popen:
    from gw_broker import USERS
    cmd = ["mosquitto_sub", "-h", "127.0.0.1", "-p", str(port), "-u", "headset", "-P", USERS["headset"], "-t", topic,
           "-v"]
    if count:
        cmd += ["-C", str(count)]
    return subprocess.Popen(cmd, stdout=open(out, "w"), stderr=subprocess.PIPE, text=True)
