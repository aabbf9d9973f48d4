r"""`StationClient`: the host side of the pressure-station protocol over pyserial.

One call, one exchange: write a command, read lines until its answer or ``timeout_s``; it never
raises for anything the line or the device does, and returns either the answer or a
:class:`ClientError` whose ``kind`` is also counted in :class:`ClientCounters`:

    client = StationClient("/dev/ttyACM0")
    client.set_reference(1.2)
    result = client.request_sample()        # StampedSample (stamp_ns = CLOCK_REALTIME at the request)
    client.counters.snapshot()              # timeouts, garbage, checksum, ..., reconnects

The host stamp is taken immediately before the request is written (not at the answer, not at the
midpoint): the board samples its filtered state when the request arrives, 0.7 ms of wire time
later at 115200 baud, while the answer's arrival also includes 4 ms of wire time and the host's
scheduling. The request time is the one the host controls, so the 10 Hz grid of stamps is as
regular as the host's clock and the camera frame taken at the same stamp pairs with it.

Before each command stale input (a late answer to an earlier request, noise) is read, counted as
``stale_bytes`` and discarded. Garbage in front of an answer (``\x93\xff$SMP,...``) is counted and
cut off at the ``$``, so the answer still counts. A gap in the board's sample counter is counted
as ``lost_answers``. When the device disappears (SerialException / OSError: unplugged USB, closed
pty) the port is closed and reopened with exponential backoff (``reconnect_min_s`` doubling up to
``reconnect_max_s``; :class:`~softtwin.serialio.client.ReconnectingPort`, shared with the sensor
board); meanwhile each call returns a ``device_gone`` error at once, so a caller's loop keeps its rate.
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any, Callable

import serial

from softtwin.serialio.client import DEVICE_ERRORS, LinkCounters, ReconnectingPort
from softtwin.station import protocol as proto

log = logging.getLogger(__name__)

ERROR_KINDS = ("timeout", "device_gone", "unexpected") + tuple(f.value for f in proto.Fault)


@dataclass
class ClientCounters(LinkCounters):
    """Everything the client saw; ``errors`` counts per kind (timeout, garbage, checksum, ...)."""

    commands: int = 0
    samples: int = 0
    acks: int = 0
    errors: Counter = field(default_factory=Counter)
    consecutive_failures: int = 0
    stale_bytes: int = 0
    lost_answers: int = 0
    last_error: str = ""

    def snapshot(self) -> dict[str, Any]:
        out = {k: v for k, v in self.__dict__.items() if k != "errors"}
        out["errors"] = {k: int(self.errors.get(k, 0)) for k in ERROR_KINDS if self.errors.get(k, 0)}
        out["errors_total"] = int(sum(self.errors.values()))
        return out


@dataclass(frozen=True)
class StampedSample:
    sample: proto.Sample
    stamp_ns: int         # CLOCK_REALTIME just before the request was written
    round_trip_s: float   # request written -> answer parsed


@dataclass(frozen=True)
class ClientError:
    kind: str             # one of ERROR_KINDS
    detail: str
    stamp_ns: int = 0

    def __str__(self) -> str:
        return f"{self.kind}: {self.detail}"


class StationClient(ReconnectingPort):
    """The pressure station on a serial URL (device path, pty path, or any pyserial URL).

    Use from one thread; :attr:`counters` may be read and :meth:`close` called from any thread
    (the exchange in flight finishes first).
    """

    def __init__(self, url: str, *, baud: int = proto.DEFAULT_BAUD, timeout_s: float = 0.05,
                 reconnect_min_s: float = 0.05, reconnect_max_s: float = 2.0,
                 opener: Callable[..., Any] | None = None) -> None:
        if not (timeout_s > 0):
            raise ValueError("timeout_s must be positive")
        if baud <= 0:
            raise ValueError("baud must be positive")
        super().__init__(url, label=f"station {url}", baud=baud, timeout_s=timeout_s, counters=ClientCounters(),
                         reconnect_min_s=reconnect_min_s, reconnect_max_s=reconnect_max_s, opener=opener)
        self.counters: ClientCounters
        self._splitter = proto.LineSplitter()
        self._last_counter: int | None = None

    def _on_open(self) -> None:
        self._splitter.clear()

    # --- exchanges -------------------------------------------------------------------------------
    def set_reference(self, reference_bar: float) -> proto.Ack | ClientError:
        """Closed loop at this reference (bar); the board's acknowledgement or an error."""
        if not 0.0 <= reference_bar <= proto.MAX_REFERENCE_BAR:
            raise ValueError(f"reference {reference_bar} bar outside [0, {proto.MAX_REFERENCE_BAR}]")
        return self._exchange(proto.encode_reference(reference_bar), proto.Ack)

    def set_duty(self, duty: float) -> proto.Ack | ClientError:
        """Open loop at this valve duty (0-0.7)."""
        if not 0.0 <= duty <= proto.MAX_DUTY:
            raise ValueError(f"duty {duty} outside [0, {proto.MAX_DUTY}]")
        return self._exchange(proto.encode_duty(duty), proto.Ack)

    def request_sample(self) -> StampedSample | ClientError:
        return self._exchange(proto.encode_sample_request(), proto.Sample)

    def _fail(self, kind: str, detail: str, stamp_ns: int) -> ClientError:
        c = self.counters
        c.errors[kind] += 1
        c.consecutive_failures += 1
        err = ClientError(kind, detail, stamp_ns)
        c.last_error = str(err)
        return err

    def _exchange(self, command: bytes, want: type):
        with self._port(wait=False) as ser:
            if ser is None:
                why = "client closed" if self.closed else (self.open_error or f"{self.url} is not available")
                return self._fail("device_gone", why if self.closed else f"{why} (reconnecting)", time.time_ns())
            return self._exchange_open(ser, command, want)

    def _exchange_open(self, ser: Any, command: bytes, want: type):
        stamp_ns = time.time_ns()
        try:
            self._discard_stale()
            stamp_ns = time.time_ns()
            t0 = time.perf_counter()
            ser.write(command)
            self.counters.commands += 1
            result = self._read_answer(want, t0 + self.timeout_s, stamp_ns)
        except serial.SerialTimeoutException:  # the write did not finish in time: a slow line, not a lost device
            return self._fail("timeout", f"write not done within {self.timeout_s * 1e3:.0f} ms", stamp_ns)
        except DEVICE_ERRORS as exc:
            self._lost(exc)
            return self._fail("device_gone", f"{type(exc).__name__}: {exc}", stamp_ns)
        if isinstance(result, ClientError):
            return result
        self.counters.consecutive_failures = 0
        if isinstance(result, proto.Sample):
            c = self.counters
            c.samples += 1
            if self._last_counter is not None and result.counter > self._last_counter + 1:
                c.lost_answers += result.counter - self._last_counter - 1
            self._last_counter = result.counter
            return StampedSample(result, stamp_ns, time.perf_counter() - t0)
        self.counters.acks += 1
        return result

    def _discard_stale(self) -> None:
        waiting = self._ser.in_waiting
        if waiting:
            self.counters.stale_bytes += len(self._ser.read(waiting))
        pending = self._splitter.pending
        if pending:
            self.counters.stale_bytes += len(pending)
        self._splitter.clear()

    def _read_answer(self, want: type, deadline: float, stamp_ns: int):
        ser = self._ser
        while True:
            remaining = deadline - time.perf_counter()
            if remaining <= 0:
                partial = self._splitter.pending
                detail = (f"answer cut off after {len(partial)} bytes" if partial
                          else f"no answer within {self.timeout_s * 1e3:.0f} ms")
                return self._fail("timeout", detail, stamp_ns)
            waiting = ser.in_waiting
            if not waiting:
                self._set_timeout(remaining)
            data = ser.read(waiting or 1)
            if not data:
                continue
            for item in self._splitter.feed(data):
                result = self._consider(item, want, stamp_ns)
                if result is not None:  # the answer, or a broken line in its place (one line per command)
                    return result

    def _consider(self, item: bytes | proto.ProtocolError, want: type, stamp_ns: int):
        """A parsed answer of the wanted type, None to keep reading, or a counted error."""
        if isinstance(item, proto.ProtocolError):
            return self._fail(item.fault.value, item.detail, stamp_ns)
        start = item.find(b"$")
        if start > 0:  # noise in front of an answer: count it, keep the answer
            self.counters.errors["garbage"] += 1
            item = item[start:]
        msg = proto.parse_board_line(item)
        if isinstance(msg, proto.ProtocolError):
            return self._fail(msg.fault.value, msg.detail, stamp_ns)
        if isinstance(msg, proto.BoardRefusal):
            return self._fail("board_error", f"the board refused the command: {msg.code}", stamp_ns)
        if not isinstance(msg, want):
            self.counters.errors["unexpected"] += 1
            return None
        return msg
