"""One MQTT connection (paho 2.x): credentials, TLS, last-will, reconnect with backoff, no backlog.

The connection runs its own network thread (paho's external-loop API, not `loop_start`), so that
`publish` writes the packet to the socket in the caller's thread: with `loop_start`, every publish
woke paho's thread through a socket pair and that thread wrote it, two thread switches and a
select per pose under one GIL. Our thread only reads (acks, pings), keeps the connection alive and
writes what a full socket left behind; one lock orders it with the publishers. It reconnects with
exponential backoff, capped at `reconnect_max_s` (0.5 s by default, so the link is back within about
half a second of the broker's return). Publishing is gated on our own connected flag: a QoS 0 publish
while disconnected is dropped and counted, never queued (paho would otherwise queue it and flush a
stale backlog after the reconnect). What must be there after every (re)connect, the retained rig and
status, comes from `on_connect_messages` each time.
"""

from __future__ import annotations

import logging
import select
import socket
import ssl
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Callable
from urllib.parse import urlsplit

import paho.mqtt.client as mqtt

from softtwin.errors import SofttwinError

log = logging.getLogger(__name__)

MQTT_VERSIONS = {"3.1.1": mqtt.MQTTv311, "5": mqtt.MQTTv5}
Message = tuple[str, bytes, int, bool]  # topic, payload, qos, retain


class MqttConfigError(SofttwinError, ValueError):
    """Flags or files that cannot make an MQTT connection."""


def parse_broker_url(url: str) -> tuple[str, int, bool]:
    """`mqtt://HOST[:PORT]` (1883) or `mqtts://HOST[:PORT]` (8883, TLS) -> (host, port, tls)."""
    parts = urlsplit(url)
    if parts.scheme not in ("mqtt", "mqtts") or not parts.hostname:
        raise MqttConfigError(f"--broker must look like mqtt://HOST:PORT or mqtts://HOST:PORT, got {url!r}")
    if parts.path not in ("", "/") or parts.query or parts.username:
        raise MqttConfigError(f"--broker takes no path, query or user ({url!r}): use --username/--password-file")
    try:
        port = parts.port
    except ValueError:
        raise MqttConfigError(f"invalid port in --broker {url!r}") from None
    tls = parts.scheme == "mqtts"
    return parts.hostname, port or (8883 if tls else 1883), tls


def read_password_file(path: Path) -> str:
    """The password: the first line of the file, without its line end."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise MqttConfigError(f"cannot read the password file {path}: {exc}") from None
    password = text.splitlines()[0] if text else ""
    if not password:
        raise MqttConfigError(f"the password file {path} is empty")
    return password


@dataclass(frozen=True)
class MqttConfig:
    host: str
    port: int = 1883
    username: str | None = None
    password: str | None = None
    tls: bool = False
    cafile: Path | None = None
    mqtt_version: str = "3.1.1"
    keepalive_s: int = 30
    reconnect_min_s: float = 0.1
    reconnect_max_s: float = 0.5

    def __post_init__(self) -> None:
        if self.mqtt_version not in MQTT_VERSIONS:
            raise MqttConfigError(f"--mqtt-version must be one of {', '.join(MQTT_VERSIONS)}, "
                                  f"got {self.mqtt_version!r}")
        if not 0 < self.port < 65536:
            raise MqttConfigError(f"broker port {self.port} out of range")
        if self.password is not None and self.username is None:
            raise MqttConfigError("a password needs --username")
        if self.cafile is not None:
            if not self.tls:
                raise MqttConfigError("--cafile needs --tls (or an mqtts:// broker)")
            if not Path(self.cafile).is_file():
                raise MqttConfigError(f"CA file {self.cafile} does not exist")
        if not 0 < self.reconnect_min_s <= self.reconnect_max_s:
            raise MqttConfigError("reconnect delays must satisfy 0 < min <= max")
        if self.keepalive_s < 1:
            raise MqttConfigError("keepalive must be at least 1 s")


def _no_delay(sock) -> None:
    """TCP_NODELAY on the broker connection: paho leaves Nagle on, which held each small pose back
    until the previous one was acknowledged (measured on loopback at 200 Hz: publish -> subscriber
    p50 15-17 ms with Nagle, 0.26-0.35 ms without)."""
    try:
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    except (OSError, AttributeError):  # not a TCP socket (e.g. a unix socket or websockets transport)
        pass


class MqttLink:
    """A connection that keeps itself up; `publish` never blocks on the network and never queues while down."""

    def __init__(self, config: MqttConfig, client_id: str, will: Message | None = None,
                 on_connect_messages: Callable[[], list[Message]] = lambda: []) -> None:
        self.config = config
        self.client_id = client_id
        self._on_connect_messages = on_connect_messages
        self._lock = threading.Lock()  # the counters
        self._io = threading.Lock()  # the paho client: our network thread and the publishers
        self._connected = threading.Event()
        self._stop = threading.Event()
        self._closing = False
        self._backoff_s = config.reconnect_min_s
        self._thread: threading.Thread | None = None
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self.connects = 0
        self.connection_losses = 0
        self.published = 0
        self.dropped_disconnected = 0
        self.last_error = ""
        v5 = config.mqtt_version == "5"
        kwargs = {} if v5 else {"clean_session": True}
        c = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=client_id,
                        protocol=MQTT_VERSIONS[config.mqtt_version], **kwargs)
        if config.username is not None:
            c.username_pw_set(config.username, config.password)
        if config.tls:
            c.tls_set(ca_certs=str(config.cafile) if config.cafile else None, cert_reqs=ssl.CERT_REQUIRED)
        if will is not None:
            c.will_set(will[0], will[1], qos=will[2], retain=will[3])
        c.max_inflight_messages_set(100)
        c.on_connect = self._on_connect
        c.on_disconnect = self._on_disconnect
        c.on_connect_fail = self._on_connect_fail
        self._client = c

    def start(self) -> None:
        """Connect in our network thread (a broker that is not there yet is retried with backoff)."""
        self._client.connect_async(self.config.host, self.config.port, keepalive=self.config.keepalive_s)
        self._thread = threading.Thread(target=self._network_loop, name=f"mqtt-{self.client_id}", daemon=True)
        self._thread.start()

    @property
    def connected(self) -> bool:
        return self._connected.is_set()

    def wait_connected(self, timeout_s: float) -> bool:
        return self._connected.wait(timeout_s)

    def publish(self, topic: str, payload: bytes, qos: int = 0, retain: bool = False) -> bool:
        """Write the message to the connection now; False (counted) when down: nothing is kept for later."""
        if self._connected.is_set():  # checked before the lock too: a (re)connect in progress holds it
            with self._io:
                info = (self._client.publish(topic, payload, qos=qos, retain=retain)
                        if self._connected.is_set() else None)
                backlog = info is not None and self._client.want_write()
            if backlog:  # a full socket kept part of it: the network thread writes the rest when it drains
                self._wake()
            if info is not None and info.rc == mqtt.MQTT_ERR_SUCCESS:
                with self._lock:
                    self.published += 1
                return True
        with self._lock:
            self.dropped_disconnected += 1
        return False

    # -- the network thread ---------------------------------------------------------------------
    def _wake(self) -> None:
        try:
            self._wake_w.send(b"\0")
        except (BlockingIOError, OSError):  # already awake (buffer full) or closing
            pass

    def _network_loop(self) -> None:
        first = True
        while not self._stop.is_set():
            sock = self._client.socket()
            if sock is None:
                if not first:
                    if self._stop.wait(self._backoff_s):
                        break
                    self._backoff_s = min(2.0 * self._backoff_s, self.config.reconnect_max_s)
                first = False
                self._connect_once()
                continue
            self._io_once(sock)

    def _connect_once(self) -> None:
        try:
            with self._io:
                self._client.reconnect()
        except (OSError, ValueError):  # refused, unreachable, TLS handshake failed: retried after the backoff
            self._on_connect_fail(self._client, None)

    def _io_once(self, sock) -> None:
        """Wait for the broker (acks, pings), a backlog or a wake-up; then read, write and keep alive."""
        pending = getattr(sock, "pending", None)
        ready = bool(pending and pending())  # TLS: bytes already decrypted wait in the SSL object
        try:
            r = select.select([sock, self._wake_r], [sock] if self._client.want_write() else [], [],
                              0.0 if ready else 1.0)[0]
        except (OSError, ValueError, TypeError):  # closed meanwhile by a failed write in a publisher
            r = []
        if self._wake_r in r:
            try:
                self._wake_r.recv(4096)
            except (BlockingIOError, OSError):
                pass
        with self._io:
            c = self._client
            if c.socket() is not sock:
                return
            rc = c.loop_read() if (ready or sock in r) else mqtt.MQTT_ERR_SUCCESS
            if rc == mqtt.MQTT_ERR_SUCCESS and c.socket() is not None and c.want_write():
                rc = c.loop_write()
            if rc == mqtt.MQTT_ERR_SUCCESS and c.socket() is not None:
                c.loop_misc()

    # -- paho callbacks (in the network thread, or in a publisher whose write found the link gone) ---
    def _on_connect(self, client, _userdata, _flags, reason_code, _properties) -> None:
        if reason_code.is_failure:
            self._error(f"broker {self.config.host}:{self.config.port} refused the connection: {reason_code}")
            return
        with self._lock:
            self.connects += 1
            self.last_error = ""
        self._backoff_s = self.config.reconnect_min_s
        _no_delay(client.socket())
        log.info("%s: connected to %s:%d", self.client_id, self.config.host, self.config.port)
        for topic, payload, qos, retain in self._on_connect_messages():
            client.publish(topic, payload, qos=qos, retain=retain)
        self._connected.set()

    def _on_disconnect(self, _client, _userdata, _flags, reason_code, _properties) -> None:
        was = self._connected.is_set()
        self._connected.clear()
        if was and not self._closing:
            with self._lock:
                self.connection_losses += 1
            self._error(f"lost the broker {self.config.host}:{self.config.port} ({reason_code}); reconnecting")

    def _on_connect_fail(self, _client, _userdata) -> None:
        self._error(f"cannot reach the broker {self.config.host}:{self.config.port}; retrying")

    def _error(self, message: str) -> None:
        with self._lock:
            repeated = message == self.last_error
            self.last_error = message
        if not repeated:
            log.warning("%s: %s", self.client_id, message)

    def counters(self) -> dict:
        with self._lock:
            return {"connected": self.connected, "connects": self.connects, "connection_losses": self.connection_losses,
                    "published": self.published, "dropped_disconnected": self.dropped_disconnected,
                    "last_error": self.last_error}

    def close(self, final: list[Message] = (), timeout_s: float = 2.0) -> None:
        """Publish `final` (e.g. status offline) if connected, then disconnect cleanly."""
        self._closing = True
        if self._connected.is_set():
            with self._io:
                infos = [self._client.publish(t, p, qos=q, retain=r) for t, p, q, r in final]
            self._wake()
            for info in infos:  # the network thread reads the acks meanwhile
                try:
                    info.wait_for_publish(timeout_s)
                except (RuntimeError, ValueError):
                    pass
        with self._io:
            self._client.disconnect()
        self._stop.set()
        self._wake()
        if self._thread is not None:
            self._thread.join(timeout=timeout_s)
        self._connected.clear()
        self._wake_r.close()
        self._wake_w.close()
