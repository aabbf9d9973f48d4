"""`ReconnectingPort`: a pyserial port opened lazily, reopened with backoff, and closed only between exchanges.

A subclass writes its protocol and does each exchange inside ``with self._port(wait) as ser:``;
``ser`` is the open port, or None when the client is closed or the device is not back yet. On a
device error (:data:`DEVICE_ERRORS`: unplugged USB, closed pty) the subclass calls
:meth:`ReconnectingPort._lost`; the port is closed and reopened by URL with exponential backoff
(``reconnect_min_s`` doubling up to ``reconnect_max_s``), the outage counted in
:class:`LinkCounters` (``disconnects``, ``reconnects``, ``gap_s``, ``last_gap_s``).

One thread does the exchanges; :meth:`ReconnectingPort.close` may come from any thread. It wakes an
exchange waiting out the backoff, then waits for the exchange in flight to finish before it closes
the port. Closing the port under a pyserial read is what made every normal stop of
``softtwin run --source serial:`` end with a ``TypeError`` traceback and a dropped frame.
"""

from __future__ import annotations

import logging
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Callable, Iterator, Self

import serial

try:  # tcflush on a hung-up pty raises termios.error, which is not an OSError
    import termios
    DEVICE_ERRORS: tuple[type[BaseException], ...] = (serial.SerialException, OSError, termios.error)
except ImportError:  # pragma: no cover - Windows
    DEVICE_ERRORS = (serial.SerialException, OSError)

log = logging.getLogger(__name__)


@dataclass
class LinkCounters:
    """The port's own history; the clients' counters extend it with their protocol's."""

    connects: int = 0          # successful opens, the first one included
    disconnects: int = 0       # the device went away while open
    reconnects: int = 0        # successful opens after a disconnect
    open_failures: int = 0
    gap_s: float = 0.0         # total time between a disconnect and the next successful open
    last_gap_s: float = 0.0


class ReconnectingPort:
    """A serial URL (device path, pty path, ``loop://``, any pyserial URL) that survives its device.

    ``label`` names the device in log lines; ``counters`` is the subclass's :class:`LinkCounters`;
    ``opener`` replaces ``serial.serial_for_url`` (same signature); ``exclusive`` asks pyserial for
    an exclusive lock; open failures are logged at most once per ``log_interval_s``.
    """

    def __init__(self, url: str, *, label: str, baud: int, timeout_s: float, counters: LinkCounters,
                 reconnect_min_s: float = 0.05, reconnect_max_s: float = 2.0, log_interval_s: float = 10.0,
                 opener: Callable[..., Any] | None = None, exclusive: bool = False) -> None:
        self.url, self.baud, self.timeout_s = url, baud, timeout_s
        self.label = label
        self.counters = counters
        self.reconnect_min_s = reconnect_min_s
        self.reconnect_max_s = max(reconnect_max_s, reconnect_min_s)
        self._log_interval_s = log_interval_s
        self._opener = opener or serial.serial_for_url
        self._exclusive = exclusive
        self._ser: Any = None
        self._closed = False
        self._io = threading.RLock()   # held for a whole exchange; close() takes it to close the port
        self._wake = threading.Event()
        self._backoff = reconnect_min_s
        self._next_attempt = 0.0
        self._gone_since: float | None = None
        self._open_error = ""
        self._open_log_at = -float("inf")
        self._timeout_set: float | None = None

    # --- life cycle ------------------------------------------------------------------------------
    @property
    def connected(self) -> bool:
        return self._ser is not None

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def open_error(self) -> str:
        """Why the last open failed ("" after a successful open)."""
        return self._open_error

    def open(self) -> bool:
        """Try to open the port now (ignoring the backoff); True when open. Not logged: the caller has the answer."""
        with self._io:
            self._next_attempt = 0.0
            return self._try_open(wait=False, quiet=True)

    def close(self) -> None:
        """Wake a waiting exchange, let the one in flight finish, then close the port; later exchanges get None."""
        self._closed = True
        self._wake.set()
        with self._io:
            self._close_port()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _on_open(self) -> None:
        """Called after every successful open, with the port set (a subclass resets its line state)."""

    # --- exchanges -------------------------------------------------------------------------------
    @contextmanager
    def _port(self, wait: bool) -> Iterator[Any]:
        """The open port for one exchange, or None; with ``wait`` a pending reopen is waited for (at most timeout_s)."""
        with self._io:
            yield self._ser if self._try_open(wait=wait) else None

    def _set_timeout(self, seconds: float) -> None:
        # pyserial reconfigures the port (tcsetattr) on every timeout change; skip tiny changes
        if self._timeout_set is None or abs(self._timeout_set - seconds) > 0.002:
            self._ser.timeout = seconds
            self._timeout_set = seconds

    def _lost(self, exc: BaseException) -> None:
        """The device went away during an exchange: close the port and schedule the reopen."""
        self._close_port()
        if self._closed:
            return
        self.counters.disconnects += 1
        self._gone_since = time.monotonic()
        self._backoff = self.reconnect_min_s
        self._next_attempt = self._gone_since + self._backoff
        log.warning("%s: device gone (%s); reconnecting", self.label, exc)

    # --- the port --------------------------------------------------------------------------------
    def _close_port(self) -> None:
        ser, self._ser = self._ser, None
        self._timeout_set = None
        if ser is not None:
            try:
                ser.close()
            except Exception:  # noqa: BLE001 - closing a dead port may fail in any way
                pass

    def _try_open(self, wait: bool, quiet: bool = False) -> bool:
        if self._closed:
            return False
        if self._ser is not None:
            return True
        now = time.monotonic()
        if now < self._next_attempt:
            if not wait:
                return False
            self._wake.wait(min(self._next_attempt - now, self.timeout_s))
            if self._closed or time.monotonic() < self._next_attempt:
                return False
        kwargs: dict[str, Any] = {"baudrate": self.baud, "timeout": self.timeout_s, "write_timeout": self.timeout_s}
        if self._exclusive:
            kwargs["exclusive"] = True
        try:
            self._ser = self._opener(self.url, **kwargs)
        except DEVICE_ERRORS + (ValueError,) as exc:
            self._open_failed(exc, quiet)
            return False
        self._timeout_set = self.timeout_s
        self._open_error = ""
        self._open_log_at = -float("inf")
        self._backoff = self.reconnect_min_s
        self.counters.connects += 1
        if self._gone_since is not None:
            gap = time.monotonic() - self._gone_since
            self._gone_since = None
            self.counters.reconnects += 1
            self.counters.gap_s += gap
            self.counters.last_gap_s = gap
            log.warning("%s: reconnected after %.2f s", self.label, gap)
        self._on_open()
        return True

    def _open_failed(self, exc: BaseException, quiet: bool) -> None:
        self.counters.open_failures += 1
        self._open_error = f"cannot open {self.url}: {exc}"
        now = time.monotonic()
        self._next_attempt = now + self._backoff
        self._backoff = min(self._backoff * 2, self.reconnect_max_s)
        if not quiet and now - self._open_log_at >= self._log_interval_s:
            log.warning("%s: cannot open (%s); retrying every <= %.1f s", self.label, exc, self.reconnect_max_s)
            self._open_log_at = now
