"""The gateway's Zenoh side: armature streams in, validated local Unity poses out to MQTT (and a WebSocket).

One wildcard subscriber on `softtwin/*/armature` steps in Zenoh's receive thread: the robot id of
the key is validated once per key (and, with `--robot`, must be one of those), the payload decoded
(or read straight out when all but its numbers equal the robot's last accepted payload: layout.py), the
pose checked against the rig and converted to flat floats, then offered to the latest-wins rate limit;
what may go is published at once (written to the broker's socket in this thread), what is held goes
from the flusher thread when its slot comes. Anything that fails is counted (per robot on
`softtwin/<robot>/diag/gateway`, gateway-wide on `softtwin/@status/gateway`, and in the exit summary)
and never forwarded.

Each robot gets its own MQTT connection, because a last-will belongs to a connection: when the
gateway dies, the broker marks each of its robots offline.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, NamedTuple, Protocol

import numpy as np
import zenoh

from softtwin import keys
from softtwin.bus.diagnostics import StageCounters
from softtwin.bus.publisher import StreamPublisher
from softtwin.errors import ConfigError
from softtwin.gateway.coords import PoseError, unity_local_flat, unity_local_values
from softtwin.gateway.formats import armature_binary, armature_json_values, status_json, topic
from softtwin.gateway.layout import ArmatureLayout, learn_layout
from softtwin.gateway.mqtt_link import Message
from softtwin.gateway.ratelimit import LatestWins, RateLimitConfig
from softtwin.gateway.rig_assets import RigAssets
from softtwin.ids import InvalidRobotIdError, validate_robot_id
from softtwin.msgs import ARMATURE_POSE, header, stamp_to_ns

log = logging.getLogger(__name__)
STAGE = "gateway"
FORMATS = ("json", "binary")


class Link(Protocol):
    def start(self) -> None: ...
    def publish(self, topic: str, payload: bytes, qos: int = 0, retain: bool = False) -> bool: ...
    def counters(self) -> dict: ...
    def close(self, final: list[Message] = ..., timeout_s: float = ...) -> None: ...


class Fanout(Protocol):
    def publish(self, topic: str, payload: bytes | str, retain: bool = False) -> None: ...
    def add_file(self, url_path: str, data: bytes, content_type: str) -> None: ...


LinkFactory = Callable[[str, Message, Callable[[], list[Message]]], Link]  # robot, will, on-connect messages


@dataclass(frozen=True)
class GatewayConfig:
    robots: tuple[str, ...] = ()
    """Robots to forward; empty: every robot seen on the bus (ids validated)."""
    max_rate_hz: float = 60.0
    fmt: str = "json"
    gateway_id: str = "gateway"
    max_robots: int = 256
    diag_period_s: float = 1.0

    def __post_init__(self) -> None:
        for r in self.robots:
            validate_robot_id(r)
        if self.fmt not in FORMATS:
            raise ConfigError(f"--format must be one of {', '.join(FORMATS)}, got {self.fmt!r}")
        RateLimitConfig(self.max_rate_hz)
        if self.max_robots < 1 or self.diag_period_s <= 0:
            raise ConfigError("max_robots must be >= 1 and diag_period_s > 0")


@dataclass
class _Robot:
    name: str
    link: Link
    counters: StageCounters
    seq: int = 0
    invalid_pose: int = 0
    last_stamp_ns: int = 0
    frame: str = ""
    topic_json: str = ""
    topic_bin: str = ""
    layout: ArmatureLayout | None = None
    """Of the robot's last payload that decoded and matched the rig: the next ones read without the decoder."""

    def __post_init__(self) -> None:
        self.frame = f"{self.name}/base"
        self.topic_json = topic(self.name, "armature")
        self.topic_bin = topic(self.name, "armature/bin")


class _Pose(NamedTuple):
    stamp_ns: int
    values: list[float]
    """Flat local Unity poses: px, py, pz, qx, qy, qz, qw per bone (`unity_local_values`)."""


@dataclass
class GatewayCounters:
    invalid_robot: int = 0
    unknown_robot: int = 0
    robot_limit: int = 0
    last_invalid_key: str = ""
    _lock: threading.Lock = field(default_factory=threading.Lock)


class GatewayNode:
    """Subscribes, converts, rate-limits and publishes; `close()` marks every robot offline."""

    def __init__(self, session: zenoh.Session, config: GatewayConfig, rig: RigAssets, registry,
                 link_factory: LinkFactory, fanout: Fanout | None = None,
                 clock_ns: Callable[[], int] = time.time_ns) -> None:
        self.config = config
        self.rig = rig
        self._session = session
        self._registry = registry
        self._codec = registry.codec(ARMATURE_POSE)
        self._link_factory = link_factory
        self._fanout = fanout
        self._clock_ns = clock_ns
        self._limiter: LatestWins[_Pose] = LatestWins(RateLimitConfig(config.max_rate_hz))
        self._lock = threading.Condition()
        self._robots: dict[str, _Robot] = {}
        self._by_key: dict[str, _Robot] = {}  # admitted robots by their armature key: the hot path's lookup
        self._diag_pubs: dict[str, StreamPublisher] = {}
        self.counters = GatewayCounters()
        self._rig_names = list(rig.names)
        self._rig_names_t = tuple(str(n) for n in rig.names)
        self._rig_parents = tuple(int(x) for x in rig.parents)
        self._rig_parents_i32 = np.asarray(self._rig_parents, dtype=np.int32).tobytes()
        self._closed = False
        self._stop = threading.Event()
        self._status_pub = session.declare_publisher(keys.status_key(STAGE),
                                                     encoding=zenoh.Encoding("application/json"))
        for r in config.robots:
            self._robot(r)
        self._flusher = threading.Thread(target=self._flush_loop, name="gateway-flush", daemon=True)
        self._flusher.start()
        self._diag_thread = threading.Thread(target=self._diag_loop, name="gateway-diag", daemon=True)
        self._diag_thread.start()
        self._sub = session.declare_subscriber(f"{keys.ROOT}/*/{keys.stream('armature').name}",
                                               zenoh.handlers.Callback(self._on_sample, indirect=False))

    # -- robots -------------------------------------------------------------------------------
    def _messages_on_connect(self, robot: str) -> list[Message]:
        return [(topic(robot, "rig"), self.rig.rig_payload(robot), 1, True),
                (topic(robot, "status"), self._status(robot, True), 1, True)]

    def _status(self, robot: str, online: bool) -> bytes:
        return status_json(robot, online, self.config.gateway_id, self._clock_ns())

    def _robot(self, name: str) -> _Robot:
        """The robot's state, created (and its MQTT connection started) the first time. Under self._lock
        or before the subscriber exists."""
        state = self._robots.get(name)
        if state is None:
            will = (topic(name, "status"), self._status(name, False), 1, True)
            link = self._link_factory(name, will, lambda: self._messages_on_connect(name))
            state = _Robot(name, link, StageCounters(STAGE, name))
            self._robots[name] = state
            self._diag_pubs[name] = StreamPublisher(self._session, keys.diag_key(name, STAGE), keys.DIAG_TYPE,
                                                    self._registry)
            if self._fanout is not None:
                self._fanout.add_file(self.rig.glb_path(name), self.rig.glb, "model/gltf-binary")
                self._fanout.publish(topic(name, "rig"), self.rig.rig_payload(name), retain=True)
                self._fanout.publish(topic(name, "status"), self._status(name, True), retain=True)
            link.start()
        return state

    # -- the hot path ---------------------------------------------------------------------------
    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        state = self._by_key.get(key)  # a robot admitted before: its id was validated then
        if state is None:
            state = self._admit(key)
            if state is None:
                return
        elif self._closed:
            return
        state.counters.record_in()
        data = sample.payload.to_bytes()
        layout = state.layout
        known = layout.read(data) if layout is not None else None
        if known is None:
            try:
                msg = self._codec.decode(data)
            except Exception as exc:  # any malformed bytes: counted, never forwarded
                state.counters.record_decode_error()
                log.debug("undecodable armature on %s: %s", key, exc)
                return
        t0 = time.perf_counter_ns()
        try:
            if known is None:
                pose = self._convert(msg)
                state.layout = learn_layout(data, msg)
            else:
                sec, nanosec, positions_mm, orientations = known
                pose = _Pose(stamp_to_ns({"sec": sec, "nanosec": nanosec}),
                             unity_local_flat(positions_mm, orientations, self._rig_parents, layout.relative_to_parent))
        except (PoseError, ValueError, TypeError, KeyError) as exc:
            with self._lock:
                state.invalid_pose += 1
            state.counters.record_step_error()
            log.debug("invalid pose on %s: %s", key, exc)
            return
        with self._lock:
            if self._closed:
                return
            out = self._limiter.offer(state.name, pose, time.monotonic())
            if out is None:
                self._lock.notify()
                state.counters.record_no_output((time.perf_counter_ns() - t0) / 1e3)
                return
            self._send(state, out, t0)

    def _admit(self, key: str) -> _Robot | None:
        """The first sample of a key: the robot id validated, the robot filter and limit applied (counted)."""
        parsed = keys.parse_data_key(key)
        robot = parsed[0] if parsed else ""
        try:
            validate_robot_id(robot)
        except InvalidRobotIdError:
            with self.counters._lock:
                self.counters.invalid_robot += 1
                self.counters.last_invalid_key = key[:200]
            return None
        with self._lock:
            if self._closed:
                return None
            if self.config.robots and robot not in self.config.robots:
                self._count("unknown_robot")
                return None
            if robot not in self._robots and len(self._robots) >= self.config.max_robots:
                self._count("robot_limit")
                return None
            state = self._robot(robot)
            self._by_key[key] = state
        return state

    def _count(self, name: str) -> None:
        with self.counters._lock:
            setattr(self.counters, name, getattr(self.counters, name) + 1)

    def _convert(self, msg: dict) -> _Pose:
        names = msg["bone_names"]
        if not (type(names) is list and names == self._rig_names) and list(names) != self._rig_names:
            names = list(names)
            raise PoseError(f"{len(names)} bones {names[:3]}... do not match the rig of {self.rig.profile} "
                            f"({len(self._rig_names)} bones)")
        parents = msg["parent_indices"]
        same = isinstance(parents, np.ndarray) and parents.dtype == np.int32 and parents.ndim == 1 \
            and parents.tobytes() == self._rig_parents_i32  # the decoder's array: one bytes compare
        if not same and list(parents) != list(self.rig.parents):
            raise PoseError("parent indices do not match the rig")
        values = unity_local_values(msg["positions_mm"], msg["orientations_xyzw"], self._rig_parents,
                                    bool(msg["relative_to_parent"]))
        return _Pose(stamp_to_ns(msg["header"]["stamp"]), values)

    def _send(self, state: _Robot, pose: _Pose, t0_ns: int) -> None:
        """Encode with the next seq and publish; under self._lock, so a robot's messages stay in order."""
        try:
            js = None
            if self.config.fmt == "json" or self._fanout is not None:
                js = armature_json_values(state.seq, pose.stamp_ns, state.frame, self._rig_names_t, pose.values)
            if self.config.fmt == "json":
                sent = state.link.publish(state.topic_json, js)
            else:
                v = np.array(pose.values).reshape(-1, 7)
                sent = state.link.publish(state.topic_bin,
                                          armature_binary(state.seq, pose.stamp_ns, v[:, :3], v[:, 3:]))
        except PoseError as exc:
            state.invalid_pose += 1
            state.counters.record_step_error()
            log.debug("%s: pose refused by the encoder: %s", state.name, exc)
            return
        if js is not None and self._fanout is not None:
            self._fanout.publish(state.topic_json, js)
        step_us = (time.perf_counter_ns() - t0_ns) / 1e3
        if sent:
            state.seq += 1
            state.last_stamp_ns = pose.stamp_ns
            state.counters.record_out(step_us, (self._clock_ns() - pose.stamp_ns) / 1e3)
        else:
            state.counters.record_drop()

    def _flush_loop(self) -> None:
        with self._lock:
            while not self._closed:
                due = self._limiter.next_due_s()
                now = time.monotonic()
                if due is None or due > now:
                    self._lock.wait(None if due is None else due - now)
                    continue
                for robot, pose in self._limiter.take_due(now):
                    self._send(self._robots[robot], pose, time.perf_counter_ns())

    # -- reporting --------------------------------------------------------------------------------
    def summary(self) -> dict:
        with self._lock:
            robots = dict(self._robots)
            superseded = {r: self._limiter.superseded(r) for r in robots}
            invalid = {r: s.invalid_pose for r, s in robots.items()}
            seqs = {r: s.seq for r, s in robots.items()}
        with self.counters._lock:
            c = self.counters
            top = {"invalid_robot_id": c.invalid_robot, "unknown_robot": c.unknown_robot,
                   "robot_limit": c.robot_limit, "last_invalid_key": c.last_invalid_key}
        per = {}
        for r, s in robots.items():
            run = s.counters.run_summary()
            per[r] = {"in": run["in"], "sent": seqs[r], "undecodable": run["decode_errors"],
                      "invalid_pose": invalid[r], "superseded": superseded[r],
                      "step_p50_us": run["step_p50_us"], "step_p99_us": run["step_p99_us"], "mqtt": s.link.counters()}
        return {"gateway": self.config.gateway_id, **top, "robots": per}

    def _diag_loop(self) -> None:
        last = time.monotonic()
        while not self._stop.wait(self.config.diag_period_s):
            now = time.monotonic()
            with self._lock:
                robots = list(self._robots.values())
            for state in robots:
                body = state.counters.snapshot(now - last)
                body["dropped_count"] += self._limiter_superseded(state.name)
                body["header"] = header(self._clock_ns(), state.name)
                try:
                    self._diag_pubs[state.name].put(body)
                except Exception:
                    log.exception("gateway diagnostics of %s not published", state.name)
            last = now
            try:
                self._status_pub.put(json.dumps(self.summary()))
            except Exception:
                log.exception("gateway status not published")

    def _limiter_superseded(self, robot: str) -> int:
        with self._lock:
            return self._limiter.superseded(robot)

    def close(self) -> dict:
        """Stop receiving, mark every robot offline, disconnect; returns the summary."""
        self._sub.undeclare()
        with self._lock:
            self._closed = True
            self._lock.notify_all()
        self._stop.set()
        self._flusher.join(timeout=2)
        self._diag_thread.join(timeout=2)
        summary = self.summary()
        for name, state in list(self._robots.items()):
            if self._fanout is not None:
                self._fanout.publish(topic(name, "status"), self._status(name, False), retain=True)
            state.link.close([(topic(name, "status"), self._status(name, False), 1, True)])
        for pub in self._diag_pubs.values():
            pub.close()
        self._status_pub.undeclare()
        return summary
