"""`ActuatorBoard`: the I/O shell for the 2018 actuator board (pressure set point and obstacle servo).

The board takes ``P<pressure>`` (set point, 55-90 in its units) and ``A<angle>`` (obstacle
servo, degrees 0-120), each ended by the line ending, and prints ``L`` when a bellow leaks
(``shared/data/softgripper-2018/PROVENANCE.md``). The 2018 firmware's acknowledgement is not
documented; the emulator in :mod:`softtwin.acquisition.emulator` echoes an accepted command and
answers ``?<command>`` to a refused one, and :func:`parse_ack` reads exactly that. With
``require_ack=False`` (a board that answers nothing) a command counts as sent once written.

Nothing here raises for what the line does: :meth:`ActuatorBoard.command` returns an
:class:`Ack` whose ``ok`` says whether the board took the set point. The port is a
:class:`~softtwin.serialio.client.ReconnectingPort` (shared with the sensor board and the pressure
station): a device that goes away is reopened by URL with backoff, the outage counted in the
:class:`ActuatorCounters`, and :meth:`ActuatorBoard.close` from another thread lets the command in
flight finish before it closes the port.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable

from softtwin.serialio.client import DEVICE_ERRORS, LinkCounters, ReconnectingPort

PRESSURE_RANGE = (55, 90)
ANGLE_RANGE = (0, 120)


@dataclass(frozen=True)
class Ack:
    command: str
    ok: bool
    detail: str = ""
    leak: bool = False


def format_command(kind: str, value: int) -> str:
    """``P70`` / ``A45``; a value outside the board's range is a ValueError (never sent)."""
    lo, hi = {"P": PRESSURE_RANGE, "A": ANGLE_RANGE}.get(kind, (None, None))
    if lo is None:
        raise ValueError(f"unknown actuator command {kind!r}: P (pressure) or A (angle)")
    if not lo <= int(value) <= hi:
        raise ValueError(f"{kind}{value} is outside the board's range {lo}-{hi}")
    return f"{kind}{int(value)}"


def parse_ack(command: str, lines: list[str]) -> Ack:
    """The answer lines to one command -> an Ack (pure). ``L`` lines (a leak) are noted, not an answer."""
    leak = any(line == "L" for line in lines)
    for line in lines:
        if line == command:
            return Ack(command, True, "", leak)
        if line == f"?{command}":
            return Ack(command, False, "refused by the board", leak)
    answers = [line for line in lines if line != "L"]
    detail = f"unexpected answer {answers[0][:32]!r}" if answers else "no answer"
    return Ack(command, False, detail, leak)


@dataclass
class ActuatorCounters(LinkCounters):
    sent: int = 0
    acknowledged: int = 0
    failed: int = 0
    leaks: int = 0
    consecutive_failures: int = 0
    last_error: str = ""
    errors: dict = field(default_factory=dict)


class ActuatorBoard(ReconnectingPort):
    """The actuator board on a serial URL (a device, a pty, a pyserial URL).

    Opened by :meth:`open` or lazily by the first :meth:`command`. Use from one thread;
    :attr:`counters` may be read and :meth:`close` called from any thread.
    """

    def __init__(self, url: str, *, baud: int = 9600, line_ending: str = "\r\n", timeout_s: float = 0.5,
                 require_ack: bool = True, reconnect_min_s: float = 0.05, reconnect_max_s: float = 2.0,
                 opener: Callable[..., Any] | None = None) -> None:
        super().__init__(url, label=f"actuator board {url}", baud=baud, timeout_s=timeout_s,
                         counters=ActuatorCounters(), reconnect_min_s=reconnect_min_s,
                         reconnect_max_s=reconnect_max_s, opener=opener)
        self.counters: ActuatorCounters
        self.require_ack = require_ack
        self.line_ending = line_ending.encode()

    def _open_failed(self, exc: BaseException, quiet: bool) -> None:
        super()._open_failed(exc, quiet)
        self._open_error = f"cannot open the actuator board at {self.url}: {exc}"

    def command(self, kind: str, value: int) -> Ack:
        cmd = format_command(kind, value)
        c = self.counters
        c.sent += 1
        with self._port(wait=True) as ser:
            if ser is None:
                detail = ("the actuator board is closed" if self.closed
                          else f"{self.url} is not available (reconnecting)")
                return self._failed(Ack(cmd, False, detail))
            try:
                ser.reset_input_buffer()
                ser.write(cmd.encode() + self.line_ending)
                if not self.require_ack:
                    c.acknowledged += 1
                    c.consecutive_failures = 0
                    return Ack(cmd, True)
                lines = self._read_lines(ser, time.monotonic() + self.timeout_s, cmd)
            except DEVICE_ERRORS as exc:
                self._lost(exc)
                return self._failed(Ack(cmd, False, f"{type(exc).__name__}: {exc}"))
        ack = parse_ack(cmd, lines)
        c.leaks += ack.leak
        if not ack.ok:
            return self._failed(ack)
        c.acknowledged += 1
        c.consecutive_failures = 0
        return ack

    def _read_lines(self, ser: Any, deadline: float, cmd: str) -> list[str]:
        buf = bytearray()
        lines: list[str] = []
        while time.monotonic() < deadline:
            self._set_timeout(max(0.001, deadline - time.monotonic()))
            chunk = ser.read(max(1, ser.in_waiting))
            if not chunk:
                break
            buf += chunk
            *done, rest = bytes(buf).replace(b"\r\n", b"\n").replace(b"\r", b"\n").split(b"\n")
            buf = bytearray(rest)
            lines += [d.decode("ascii", "replace") for d in done if d]
            if any(line in (cmd, f"?{cmd}") for line in lines):
                break
        return lines

    def _failed(self, ack: Ack) -> Ack:
        c = self.counters
        c.failed += 1
        c.consecutive_failures += 1
        c.last_error = f"{ack.command}: {ack.detail}"
        c.errors[ack.detail] = c.errors.get(ack.detail, 0) + 1
        return ack
