"""`softtwin view --live --foxglove`: the live bus served over the Foxglove WebSocket protocol.

The Foxglove app (and any client of the protocol) then shows the twin live the way it shows a
recording: one channel per Zenoh data key, laid out exactly as the recorder lays it out in MCAP
(`softtwin.record.layout.resolve_channel`: CDR with the `ros2msg` schema and every dependency for
known types, schemaless JSON, the Zenoh encoding for anything else), so the `viz/markers` and
`viz/tf` streams draw in its 3D panel and every other stream is there to plot. Payloads of an
unknown encoding (no schema, not JSON) are the exception: foxglove-sdk has no channel for them, so
they are counted (`no_channel`, `dropped_no_channel`) and not served.

The server is foxglove-sdk's (Rust, in-process): loopback by default, per-client bounded queues
that drop the oldest data for a slow client, so a viewer never holds the bus up. The Zenoh
callback only copies the payload of a channel some client subscribed to and hands it over; the
log time is the receive time, as in a recording.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from dataclasses import dataclass

import foxglove
import zenoh
from foxglove.websocket import ServerListener

from softtwin import keys
from softtwin.bus.attachment import parse_seq
from softtwin.errors import ConfigError
from softtwin.ids import validate_robot_id
from softtwin.record import layout

log = logging.getLogger(__name__)

PROTOCOL = "foxglove.sdk.v1"  # the WebSocket subprotocol foxglove-sdk 0.30 accepts (the Foxglove app offers it)
SCHEMA_ENCODING = "ros2msg"
LATCHED = tuple(s.name for s in keys.STREAMS if s.latched)


@dataclass(frozen=True)
class FoxgloveConfig:
    robot: str | None = None          # None: every robot on the bus
    host: str = "127.0.0.1"
    port: int = 8765                  # 0: any free port (see FoxgloveBridge.port)
    latched_timeout_s: float = 2.0
    message_backlog: int = 1024
    """Messages queued per client before the oldest are dropped (foxglove-sdk's bound)."""

    def __post_init__(self) -> None:
        if self.robot is not None:
            validate_robot_id(self.robot)
        if not 0 <= self.port <= 65535:
            raise ConfigError(f"--port must be in 0..65535, got {self.port}")
        if not self.host:
            raise ConfigError("the address to bind to is empty")
        if self.message_backlog < 1:
            raise ConfigError("the per-client backlog must be at least one message")

    @property
    def keyexpr(self) -> str:
        return keys.robot_keys(self.robot) if self.robot is not None else keys.ALL_DATA


class _Subscriptions(ServerListener):
    """How many clients subscribe to each channel: nobody listening, nothing copied."""

    def __init__(self) -> None:
        self.by_channel: Counter[int] = Counter()
        self.total = 0

    def on_subscribe(self, client, channel) -> None:
        self.by_channel[channel.id] += 1
        self.total += 1

    def on_unsubscribe(self, client, channel) -> None:
        self.by_channel[channel.id] = max(0, self.by_channel[channel.id] - 1)


class FoxgloveBridge:
    """Zenoh data keys -> Foxglove WebSocket channels (created as keys first appear)."""

    def __init__(self, session: zenoh.Session, config: FoxgloveConfig, registry) -> None:
        self.config = config
        self._registry = registry
        self._session = session
        self._context = foxglove.Context()
        self._subs = _Subscriptions()
        self._channels: dict[str, tuple[foxglove.Channel, str] | None] = {}  # None: refused for good
        self._lock = threading.Lock()
        self.counters: Counter[str] = Counter()
        self._server = foxglove.start_server(name="softtwin", host=config.host, port=config.port,
                                             context=self._context, server_listener=self._subs,
                                             message_backlog_size=config.message_backlog)
        self._closed = False
        try:
            self._sub = session.declare_subscriber(config.keyexpr, self._on_sample)
        except BaseException:
            self._server.stop()
            raise
        self._latched_thread = threading.Thread(target=self._query_latched, name="foxglove-latched", daemon=True)
        self._latched_thread.start()

    @property
    def port(self) -> int:
        return self._server.port

    @property
    def url(self) -> str:
        return f"ws://{self.config.host}:{self.port}"

    def app_url(self) -> str:
        """The Foxglove app's link that opens this server."""
        return self._server.app_url()

    def _channel(self, key: str, encoding: str, sample: zenoh.Sample) -> tuple[foxglove.Channel, str] | None:
        found = self._channels.get(key, False)
        if found is not False:
            return found
        with self._lock:
            found = self._channels.get(key, False)
            if found is not False or self._closed:
                return found or None
            attachment = sample.attachment.to_bytes() if sample.attachment is not None else None
            spec = layout.resolve_channel(key, encoding, layout.attachment_layout_of(attachment, parse_seq),
                                          self._registry)
            schema = None
            if spec.schema_name is not None:
                schema = foxglove.Schema(name=spec.schema_name, encoding=SCHEMA_ENCODING,
                                         data=spec.schema_text.encode())
            try:
                channel = foxglove.Channel(key, message_encoding=spec.message_encoding, schema=schema,
                                           metadata=spec.metadata(), context=self._context)
            except Exception as exc:  # schemaless bytes: foxglove-sdk's only schemaless channels are JSON
                log.warning("foxglove: no channel for %s (%s): %s", key, encoding, exc)
                self.counters["no_channel"] += 1
                self._channels[key] = None
                return None
            self._channels[key] = (channel, encoding)
            self.counters["channels"] += 1
            return self._channels[key]

    def _on_sample(self, sample: zenoh.Sample) -> None:
        if sample.kind != zenoh.SampleKind.PUT:
            return
        self.counters["received"] += 1
        key = str(sample.key_expr)
        encoding = str(sample.encoding)
        found = self._channel(key, encoding, sample)
        if found is None:
            self.counters["dropped_no_channel"] += 1
            return
        channel, first_encoding = found
        if encoding != first_encoding:  # as the recorder: one type per channel, changes refused and counted
            self.counters["refused_type_change"] += 1
            return
        if not self._subs.by_channel.get(channel.id()):
            self.counters["not_subscribed"] += 1
            return
        try:
            channel.log(sample.payload.to_bytes(), log_time=time.time_ns())
        except Exception:
            self.counters["log_errors"] += 1
            log.exception("foxglove: %s not forwarded", key)
            return
        self.counters["forwarded"] += 1

    def _query_latched(self) -> None:
        """Latched streams (the mesh topology) published before this bridge started: ask once, so
        that their channels exist; a client that subscribes later gets the next publication."""
        robot = self.config.robot if self.config.robot is not None else "*"
        for stream in LATCHED:
            try:
                for reply in self._session.get(f"{keys.ROOT}/{robot}/{stream}", timeout=self.config.latched_timeout_s):
                    if reply.ok is not None:
                        self._on_sample(reply.ok)
            except Exception:  # a session closing under us
                return

    def summary(self) -> dict:
        return {"channels": len([c for c in self._channels.values() if c is not None]),
                "subscriptions": self._subs.total, **{k: int(v) for k, v in self.counters.items()}}

    def close(self) -> None:
        with self._lock:
            self._closed = True
        try:
            self._sub.undeclare()
        except Exception:
            pass
        self._latched_thread.join(timeout=self.config.latched_timeout_s + 1)
        for found in self._channels.values():
            if found is not None:
                found[0].close()
        self._server.stop()
