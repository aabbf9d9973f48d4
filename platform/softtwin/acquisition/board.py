"""`SensorBoard`: the I/O shell around pyserial for the 2018 sensor board.

One call, one frame: :meth:`SensorBoard.read_frame` discards stale input, writes the request
byte, reads until ``count`` lines arrived or ``timeout_s`` passed, and returns a
:class:`~softtwin.acquisition.board_protocol.Frame` or a
:class:`~softtwin.acquisition.board_protocol.FrameError`. It never raises for anything the line
or the device does, so a dropped frame never stops the caller's loop:

    board = SensorBoard.from_profile("/dev/ttyACM0", load_profile("bellows-finger"))
    while not stop.is_set():
        result = board.read_frame()
        if isinstance(result, Frame):
            publish(result.counts, result.stamp_ns)
    diagnostics(board.counters.snapshot())

Every drop is counted under its :class:`~softtwin.acquisition.board_protocol.Reason` in
:class:`BoardCounters`; logging is rate-limited (the first drop at once, then at most one summary
line per ``log_interval_s``). After a bad answer the reader waits for the line to go quiet before
the next request, so the rest of a broken answer can never be read as the start of the next one.

When the device disappears (SerialException, OSError or termios.error: unplugged USB, closed
pty) the port is closed and reopened by URL with exponential backoff
(:class:`~softtwin.serialio.client.ReconnectingPort`, shared with the pressure station); meanwhile
each call waits at most ``timeout_s`` and returns a DEVICE_GONE error, so the loop neither spins
nor stops. Frames resume by themselves when the device returns; the outage is counted
(``disconnects``, ``reconnects``, ``gap_s``, ``last_gap_s``). Note that an Arduino resets when its
port is opened and may need a second or two before it answers; those requests count as timeouts.
:meth:`SensorBoard.close` from another thread lets the frame in flight finish, then closes the port.

The URL goes to ``serial.serial_for_url``: a device path, a pty path, or ``loop://`` and the
other pyserial URL handlers.
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from dataclasses import asdict, dataclass
from typing import Any, Callable

from softtwin.acquisition.board_protocol import BoardProtocol, Frame, FrameError, Reason, parse_response
from softtwin.serialio.client import DEVICE_ERRORS, LinkCounters, ReconnectingPort

log = logging.getLogger(__name__)

_BUFFER_FRAMES = 16  # a reply longer than this many maximal frames is cut and reported


@dataclass
class BoardCounters(LinkCounters):
    """What a SensorBoard has seen; plain ints and floats, for the diagnostics key.

    ``requests`` counts request bytes written; ``frames`` good frames; ``dropped`` every call that
    returned a FrameError, each of those also counted under its reason (same names as
    :class:`Reason` values), so ``frames + dropped`` is the number of ``read_frame`` calls.
    """

    requests: int = 0
    frames: int = 0
    dropped: int = 0
    garbage: int = 0
    partial_line: int = 0
    field_count: int = 0
    not_a_number: int = 0
    out_of_range: int = 0
    timeout: int = 0
    boot_message: int = 0
    device_gone: int = 0
    last_read_s: float = 0.0   # request to last byte of the latest good frame
    last_error: str = ""

    def count(self, reason: Reason) -> int:
        return getattr(self, reason.value)

    def by_reason(self) -> dict[str, int]:
        return {r.value: self.count(r) for r in Reason}

    def snapshot(self) -> dict[str, Any]:
        return asdict(self)


class _DropLog:
    """The first drop is logged at once; after that at most one summary line per interval."""

    def __init__(self, name: str, interval_s: float) -> None:
        self.name = name
        self.interval_s = interval_s
        self._pending: Counter[str] = Counter()
        self._last_log = -float("inf")
        self._window_start = time.monotonic()

    def note(self, err: FrameError) -> None:
        self._pending[err.reason.value] += 1
        now = time.monotonic()
        if now - self._last_log < self.interval_s:
            return
        total = sum(self._pending.values())
        summary = ", ".join(f"{k}={v}" for k, v in sorted(self._pending.items()))
        if self._last_log == -float("inf"):
            log.warning("%s: dropped a frame: %s", self.name, err)
        else:
            log.warning("%s: dropped %d frame(s) in the last %.1f s (%s); last: %s",
                        self.name, total, now - self._window_start, summary, err)
        self._pending.clear()
        self._last_log = now
        self._window_start = now


class SensorBoard(ReconnectingPort):
    """A 2018-protocol sensor board on a serial URL; see the module docstring.

    ``protocol`` defaults to the 2018 board (use :meth:`from_profile`); ``reconnect_min_s`` /
    ``reconnect_max_s`` bound the reopen backoff; ``log_interval_s`` is the least time between two
    drop summaries; ``quiet_s`` the silence that ends the discarding after a bad answer (default:
    two longest lines at the baud rate, at least 10 ms); ``opener`` replaces
    ``serial.serial_for_url`` (same signature); ``exclusive`` asks pyserial for an exclusive lock.
    The port is opened lazily by the first :meth:`read_frame` (or :meth:`open`). Use from one thread;
    :attr:`counters` may be read and :meth:`close` called from any thread.
    """

    def __init__(self, url: str, protocol: BoardProtocol | None = None, *, reconnect_min_s: float = 0.05,
                 reconnect_max_s: float = 2.0, log_interval_s: float = 10.0, quiet_s: float | None = None,
                 opener: Callable[..., Any] | None = None, exclusive: bool = False) -> None:
        self.protocol = p = protocol or BoardProtocol()
        super().__init__(url, label=f"sensor board {url}", baud=p.baud, timeout_s=p.timeout_s,
                         counters=BoardCounters(), reconnect_min_s=reconnect_min_s, reconnect_max_s=reconnect_max_s,
                         log_interval_s=log_interval_s, opener=opener, exclusive=exclusive)
        self.counters: BoardCounters
        # after a bad answer, wait for this much silence: two maximal lines at the line's speed
        self.quiet_s = quiet_s if quiet_s is not None else max(0.01, 2 * p.line_bytes() * 10 / p.baud)
        self._drops = _DropLog(self.label, log_interval_s)
        self._max_buffer = _BUFFER_FRAMES * p.frame_bytes()
        if p.timeout_s < 1.5 * p.frame_time_s():
            log.warning("sensor board %s: timeout %.3f s is short for a %.3f s frame at %d baud; late answers "
                        "will be dropped as timeouts", url, p.timeout_s, p.frame_time_s(), p.baud)

    @classmethod
    def from_profile(cls, url: str, profile, **kwargs: Any) -> SensorBoard:
        """A board for a RobotProfile; warns when the profile's sensor rate exceeds what the baud rate carries."""
        proto = BoardProtocol.from_profile(profile)
        limit = proto.max_frame_rate_hz()
        if profile.sensor_rate_hz > limit:
            log.warning("profile %s asks for %.0f Hz but %d baud carries at most %.1f frames/s (%d bytes per frame)",
                        profile.name, profile.sensor_rate_hz, proto.baud, limit, proto.frame_bytes())
        return cls(url, proto, **kwargs)

    # --- reading ---------------------------------------------------------------------------------
    def _read_answer(self, deadline: float) -> bytes:
        ser, eol, need = self._ser, self.protocol.line_ending, self.protocol.sensors
        buf = bytearray()
        while buf.count(eol) < need and len(buf) < self._max_buffer:
            waiting = ser.in_waiting
            if waiting:
                buf += ser.read(waiting)
                continue
            remaining = deadline - time.perf_counter()
            if remaining <= 0:
                break
            self._set_timeout(remaining)
            chunk = ser.read(1)
            if not chunk:
                break
            buf += chunk
        return bytes(buf)

    def _drain(self, limit_s: float) -> None:
        """Read and discard until the line has been quiet for quiet_s (at most limit_s)."""
        ser = self._ser
        end = time.perf_counter() + limit_s
        self._set_timeout(self.quiet_s)
        while time.perf_counter() < end:
            waiting = ser.in_waiting
            if waiting:
                ser.read(waiting)
                continue
            if not ser.read(1):
                return

    def _drop(self, err: FrameError) -> FrameError:
        c = self.counters
        c.dropped += 1
        setattr(c, err.reason.value, c.count(err.reason) + 1)
        c.last_error = str(err)
        self._drops.note(err)
        return err

    def read_frame(self) -> Frame | FrameError:
        """Request one frame and wait for it (at most ``timeout_s``, plus a short drain after a bad answer)."""
        with self._port(wait=True) as ser:
            if ser is None:
                detail = "board closed" if self.closed else f"{self.url} is not available (reconnecting)"
                return self._drop(FrameError(Reason.DEVICE_GONE, detail, stamp_ns=time.time_ns()))
            return self._request(ser)

    def _request(self, ser: Any) -> Frame | FrameError:
        p = self.protocol
        stamp_ns = time.time_ns()
        t0 = time.perf_counter()
        try:
            ser.reset_input_buffer()
            ser.write(p.request)
            self.counters.requests += 1
            data = self._read_answer(t0 + p.timeout_s)
        except DEVICE_ERRORS as exc:
            self._lost(exc)
            return self._drop(FrameError(Reason.DEVICE_GONE, f"{type(exc).__name__}: {exc}", stamp_ns=stamp_ns))
        except Exception as exc:  # noqa: BLE001 - e.g. a pyserial handler bug; keep the loop alive
            log.exception("%s: unexpected error while reading", self.label)
            self._lost(exc)
            return self._drop(FrameError(Reason.DEVICE_GONE, f"{type(exc).__name__}: {exc}", stamp_ns=stamp_ns))
        elapsed = time.perf_counter() - t0
        try:
            result = parse_response(data, p, stamp_ns)
        except Exception as exc:  # noqa: BLE001 - the parser is fuzzed never to raise; belt and braces
            log.exception("%s: parser error", self.label)
            result = FrameError(Reason.GARBAGE, f"parser error {type(exc).__name__}: {exc}", None, data[:64], stamp_ns)
        if isinstance(result, Frame):
            self.counters.frames += 1
            self.counters.last_read_s = elapsed
            return result
        if data:  # let the rest of a broken or late answer pass, so it cannot start the next frame
            try:
                self._drain(p.timeout_s)
            except DEVICE_ERRORS as exc:
                self._lost(exc)
        return self._drop(result)
