"""WebSocket fan-out of the headset topics, plus plain HTTP for the WebXR page and the rig.

Debian's mosquitto has no websockets listener, so a browser client gets the MQTT payloads from the
gateway itself: ``ws://HOST:PORT/ws`` carries text frames ``{"topic": T, "payload": <the JSON
object sent to MQTT>}`` (``viewers/PROTOCOL.md``). The server runs the ``websockets`` library on
its own asyncio loop in its own thread, so the gateway's Zenoh callbacks only hand over a string.

Latest-wins, never a backlog: ``publish`` keeps one frame per topic per client. A client that
reads slowly (TCP back-pressure makes its ``send`` wait) finds the newest frame of each topic when
it catches up; frames it never got are counted as replaced. Retained topics (rig, status) are kept
and sent first to a client that connects.
"""

from __future__ import annotations

import asyncio
import http
import json
import logging
import mimetypes
import threading
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import unquote, urlsplit

from websockets.asyncio.server import ServerConnection, serve
from websockets.datastructures import Headers
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Request, Response

from softtwin.errors import SofttwinError

WS_PATH = "/ws"
MAX_CLIENT_FRAME_BYTES = 64 * 1024
"""Clients have nothing to say; a larger frame closes that connection (1009)."""
START_TIMEOUT_S = 10.0
CLOSE_TIMEOUT_S = 5.0

_CONTENT_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
                  ".mjs": "text/javascript; charset=utf-8", ".css": "text/css; charset=utf-8",
                  ".json": "application/json", ".glb": "model/gltf-binary", ".png": "image/png",
                  ".svg": "image/svg+xml", ".md": "text/plain; charset=utf-8"}


class FanoutError(SofttwinError, RuntimeError):
    """The endpoint could not start (port taken, bad host) or was used wrongly."""


def bundled_webxr_dir() -> Path:
    """The WebXR page installed with the package (a link to ``viewers/webxr`` in a clone)."""
    return Path(__file__).resolve().parent / "webxr"


def content_type_of(path: str) -> str:
    suffix = Path(path).suffix.lower()
    return _CONTENT_TYPES.get(suffix) or mimetypes.guess_type(path)[0] or "application/octet-stream"


def encode_frame(topic: str, payload: bytes | str) -> str:
    """The text frame for one message; the payload must be one JSON value (embedded verbatim)."""
    if not isinstance(topic, str) or not topic:
        raise ValueError("a topic must be a non-empty string")
    if isinstance(payload, (bytes, bytearray, memoryview)):
        try:
            payload = bytes(payload).decode("utf-8")
        except UnicodeDecodeError as exc:
            raise ValueError(f"payload of {topic} is not UTF-8 JSON (binary payloads are MQTT-only)") from exc
    if not isinstance(payload, str):
        raise ValueError(f"payload of {topic} must be bytes or str, got {type(payload).__name__}")
    try:
        json.loads(payload, parse_constant=_refuse_constant)
    except ValueError as exc:
        raise ValueError(f"payload of {topic} is not valid JSON: {exc}") from exc
    return '{"topic":' + json.dumps(topic) + ',"payload":' + payload.strip() + "}"


def _refuse_constant(name: str):
    raise ValueError(f"{name} is not JSON (every number must be finite)")


@dataclass
class FanoutStats:
    """Counters since start (read with ``WebSocketFanout.stats()``)."""

    clients: int = 0
    connections: int = 0
    published: int = 0
    frames_sent: int = 0
    frames_replaced: int = 0
    client_frames_ignored: int = 0
    http_served: int = 0
    http_not_found: int = 0


class _Client:
    """One connection's pending frames: one slot per topic, newest wins."""

    __slots__ = ("ws", "pending", "wake")

    def __init__(self, ws: ServerConnection, retained: dict[str, str]) -> None:
        self.ws = ws
        self.pending: dict[str, str] = dict(retained)
        self.wake = asyncio.Event()
        if self.pending:
            self.wake.set()


class WebSocketFanout:
    """``ws://host:port/ws`` fan-out of headset topics and HTTP GET of the page and rig files.

    ``static_dir``: folder served for plain GETs (``/`` -> ``index.html``); ``None`` serves the page
    installed with the package (``bundled_webxr_dir()``). ``files``: url path -> bytes served as
    well (content type from the suffix); ``add_file`` adds more at any time."""

    def __init__(self, host: str, port: int, static_dir: Path | None = None,
                 files: dict[str, bytes] | None = None) -> None:
        if not isinstance(host, str) or not host:
            raise FanoutError("the websocket host must be a non-empty string")
        if not isinstance(port, int) or not 0 <= port <= 65535:
            raise FanoutError(f"the websocket port must be 0..65535, got {port!r}")
        self.host = host
        self.port = port
        self.static_dir = Path(static_dir if static_dir is not None else bundled_webxr_dir()).resolve()
        self._files: dict[str, tuple[bytes, str]] = {}
        for url_path, data in (files or {}).items():
            self.add_file(url_path, data, content_type_of(url_path))
        self._lock = threading.Lock()
        self._retained: dict[str, str] = {}
        self._incoming: dict[str, str] = {}
        self._drain_scheduled = False
        self._clients: set[_Client] = set()
        self._stats = FanoutStats()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._stop: asyncio.Event | None = None
        self._closed = False

    # -- any thread -------------------------------------------------------------------------------
    def start(self) -> int:
        """Bind and serve in a background thread; returns the bound port."""
        if self._thread is not None:
            raise FanoutError("the websocket endpoint is already started")
        if self._closed:
            raise FanoutError("the websocket endpoint is closed")
        ready = threading.Event()
        outcome: dict[str, object] = {}
        self._thread = threading.Thread(target=self._run, args=(ready, outcome), name="softtwin-websocket",
                                        daemon=True)
        self._thread.start()
        if not ready.wait(START_TIMEOUT_S):
            raise FanoutError(f"the websocket endpoint did not start within {START_TIMEOUT_S:.0f} s")
        if "error" in outcome:
            self._thread.join(CLOSE_TIMEOUT_S)
            self._thread = None
            raise FanoutError(f"cannot listen on {self.host}:{self.port}: {outcome['error']}")
        self.port = int(outcome["port"])
        return self.port

    def publish(self, topic: str, payload: bytes | str, retain: bool = False) -> None:
        """Hand a message to every client (thread-safe, never blocks on a client)."""
        frame = encode_frame(topic, payload)
        with self._lock:
            self._stats.published += 1
            if retain:
                self._retained[topic] = frame
            if topic in self._incoming:  # superseded before the loop handed it to anyone
                self._stats.frames_replaced += len(self._clients)
            self._incoming[topic] = frame
            loop = self._loop
            if loop is None or self._drain_scheduled:
                return
            self._drain_scheduled = True
        try:
            loop.call_soon_threadsafe(self._drain)
        except RuntimeError:  # the loop closed meanwhile: nobody to deliver to
            pass

    def add_file(self, url_path: str, data: bytes, content_type: str) -> None:
        """Serve ``data`` at ``url_path`` (e.g. ``/rig/f1.glb``), replacing what was there."""
        if not isinstance(url_path, str) or not url_path.startswith("/") or url_path == WS_PATH:
            raise FanoutError(f"a file path must start with '/' and not be {WS_PATH}: {url_path!r}")
        if not isinstance(data, (bytes, bytearray)):
            raise FanoutError(f"the content of {url_path} must be bytes")
        self._files[url_path] = (bytes(data), content_type)

    def stats(self) -> FanoutStats:
        with self._lock:
            return FanoutStats(**vars(self._stats))

    def close(self) -> None:
        """Close every connection (1001, going away), stop the server and join its thread."""
        self._closed = True
        loop, thread = self._loop, self._thread
        if loop is not None and self._stop is not None:
            try:
                loop.call_soon_threadsafe(self._stop.set)
            except RuntimeError:
                pass
        if thread is not None:
            thread.join(CLOSE_TIMEOUT_S + 2.0)
        self._thread = None

    def __enter__(self) -> "WebSocketFanout":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- the server thread ------------------------------------------------------------------------
    def _run(self, ready: threading.Event, outcome: dict) -> None:
        try:
            asyncio.run(self._serve(ready, outcome))
        except Exception as exc:  # reported through start(); never a traceback in the gateway
            if not ready.is_set():
                outcome["error"] = str(exc) or type(exc).__name__
                ready.set()
        finally:
            with self._lock:
                self._loop = None

    async def _serve(self, ready: threading.Event, outcome: dict) -> None:
        self._stop = asyncio.Event()
        try:
            server = await serve(self._handle, self.host, self.port, process_request=self._process_request,
                                 max_size=MAX_CLIENT_FRAME_BYTES, max_queue=4, close_timeout=2.0,
                                 ping_interval=20.0, ping_timeout=20.0, logger=_quiet_logger())
        except OSError as exc:
            outcome["error"] = exc.strerror or str(exc)
            ready.set()
            return
        sockets = list(server.sockets)
        outcome["port"] = sockets[0].getsockname()[1]
        with self._lock:
            self._loop = asyncio.get_running_loop()
            if self._incoming:
                self._drain_scheduled = True
                self._loop.call_soon(self._drain)
        ready.set()
        await self._stop.wait()
        server.close(close_connections=True)
        try:
            await asyncio.wait_for(server.wait_closed(), CLOSE_TIMEOUT_S)
        except TimeoutError:
            pass

    def _drain(self) -> None:
        with self._lock:
            incoming, self._incoming = self._incoming, {}
            self._drain_scheduled = False
            clients = list(self._clients)
        replaced = 0
        for client in clients:
            for topic, frame in incoming.items():
                if topic in client.pending:
                    replaced += 1
                client.pending[topic] = frame
            client.wake.set()
        if replaced:
            with self._lock:
                self._stats.frames_replaced += replaced

    async def _handle(self, ws: ServerConnection) -> None:
        with self._lock:
            client = _Client(ws, self._retained)
            self._clients.add(client)
            self._stats.clients = len(self._clients)
            self._stats.connections += 1
        writer = asyncio.create_task(self._write(client))
        try:
            async for _ in ws:  # clients have nothing to say: read (so pings and closes work), ignore
                with self._lock:
                    self._stats.client_frames_ignored += 1
        except ConnectionClosed:
            pass
        finally:
            writer.cancel()
            with self._lock:
                self._clients.discard(client)
                self._stats.clients = len(self._clients)

    async def _write(self, client: _Client) -> None:
        try:
            while True:
                await client.wake.wait()
                client.wake.clear()
                while client.pending:
                    batch, client.pending = client.pending, {}
                    for frame in batch.values():
                        await client.ws.send(frame)
                        with self._lock:
                            self._stats.frames_sent += 1
        except ConnectionClosed:
            pass

    # -- plain HTTP -------------------------------------------------------------------------------
    def _process_request(self, connection: ServerConnection, request: Request) -> Response | None:
        path = unquote(urlsplit(request.path).path)
        upgrade = "websocket" in request.headers.get("Upgrade", "").lower()
        if upgrade:
            return None if path == WS_PATH else self._not_found(connection, path)
        if path == WS_PATH:
            return connection.respond(http.HTTPStatus.UPGRADE_REQUIRED, "a WebSocket endpoint: connect with ws://\n")
        found = self._lookup(path)
        if found is None:
            return self._not_found(connection, path)
        data, content_type = found
        with self._lock:
            self._stats.http_served += 1
        headers = Headers([("Content-Type", content_type), ("Content-Length", str(len(data))),
                           ("Cache-Control", "no-cache"), ("Connection", "close")])
        return Response(200, "OK", headers, data)

    def _not_found(self, connection: ServerConnection, path: str) -> Response:
        with self._lock:
            self._stats.http_not_found += 1
        return connection.respond(http.HTTPStatus.NOT_FOUND, f"not found: {path[:200]}\n")

    def _lookup(self, path: str) -> tuple[bytes, str] | None:
        if path in self._files:
            return self._files[path]
        if path.endswith("/"):
            path += "index.html"
        root = self.static_dir
        candidate = (root / path.lstrip("/")).resolve()
        # the page lives behind a link in an installed package: compare against the resolved root
        if not candidate.is_relative_to(root) or not candidate.is_file():
            return None
        try:
            return candidate.read_bytes(), content_type_of(candidate.name)
        except OSError:
            return None


def _quiet_logger() -> logging.Logger:
    """The library logs every refused handshake and garbage request at ERROR; those are the
    client's problem, counted in the stats, not the gateway operator's."""
    logger = logging.getLogger("softtwin.gateway.websocket")
    logger.setLevel(logging.CRITICAL)
    return logger
