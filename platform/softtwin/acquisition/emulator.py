"""A firmware emulator of the 2018 sensor board on a pseudo-terminal, for tests, docs and demos.

    emu = BoardEmulator.from_profile(load_profile("bellows-finger"), link="/tmp/board").start()
    board = SensorBoard.from_profile(emu.path, profile)      # reads the emulator like real hardware
    emu.inject(Fault.GARBAGE)                                # the next answer carries line noise
    emu.unplug(1.0)                                          # the device vanishes for a second

or from a shell, until Ctrl-C: ``softtwin emulate-board --link /tmp/board --fault-rate 0.05``,
then e.g. ``python -m serial.tools.miniterm /tmp/board 9600`` and type ``a``.

The pty, the firmware thread, the fault queue and the unplug are
:class:`~softtwin.serialio.emulator.PtyEmulator`'s (shared with the pressure station); the slave
side is reached through a symlink (``link``; a private temporary one when none is given), which
is the stable :attr:`BoardEmulator.path` to open. Like the firmware it answers the request
byte with one ``R,G,B,C`` line per sensor (the real firmware answers any byte; the emulator only
the profile's request byte, so actuator commands can share the line). Counts come from a
pluggable function of time (:data:`CountsSource`; the default, :func:`smooth_counts`, is a
slowly varying smooth signal inside the profile's ``range_counts``).

Faults (:class:`Fault`), queued with :meth:`BoardEmulator.inject` or drawn at random per request
with ``fault_rate``: line noise, a line cut off followed by silence, a wrong field count, a
non-number, an out-of-range count, silence (the reader times out), a boot message (a failed
sensor's index alone on a line, then the answer), and an unplug: the pty is closed and the
symlink removed, and after ``unplug_s`` a new pty appears at the same path, so the reader has to
reconnect. Every answer is kept in :attr:`BoardEmulator.sent` with its clean counts, its fault
and the exact bytes written, so tests can compare what the reader got against the truth.

With ``baud_timing`` the emulator paces its answer like the wire would (10 bits per byte, 8N1,
the request byte included): a bellows-finger frame of ~85 bytes takes ~88 ms at 9600 baud. Off
by default so tests stay fast.

With ``actuator=True`` it also plays the separate actuator board: ``A<angle>`` (degrees, 0-120)
and ``P<pressure>`` (set point, 55-90), each ended by CR or LF, store the set point and are
acknowledged by echoing the command on its own line (``A45``); an invalid one is answered
``?<command>``. :meth:`BoardEmulator.leak` prints ``L`` as the board did when a bellow leaked.
The acknowledgement format is this emulator's convention; the 2018 firmware's is not documented.
"""

from __future__ import annotations

import enum
import logging
import os
import time
from collections import deque
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
from numpy.typing import ArrayLike

from softtwin.acquisition.board_protocol import BoardProtocol, Reason
from softtwin.serialio.emulator import PtyEmulator

log = logging.getLogger(__name__)

CountsSource = Callable[[float], ArrayLike]
"""Seconds since the emulator started -> ``sensors x channels`` counts, sensor-major (floats are rounded)."""

ANGLE_RANGE = (0, 120)
PRESSURE_RANGE = (55, 90)


class Fault(enum.Enum):
    """What the emulated firmware can do wrong; :attr:`reason` is what the reader should count."""

    GARBAGE = "garbage"
    PARTIAL_LINE = "partial_line"
    FIELD_COUNT = "field_count"
    NOT_A_NUMBER = "not_a_number"
    OUT_OF_RANGE = "out_of_range"
    SILENCE = "silence"
    BOOT_MESSAGE = "boot_message"
    UNPLUG = "unplug"

    @property
    def reason(self) -> Reason:
        return {Fault.SILENCE: Reason.TIMEOUT, Fault.UNPLUG: Reason.DEVICE_GONE}.get(self) or Reason(self.value)


RANDOM_FAULTS: tuple[Fault, ...] = tuple(f for f in Fault if f is not Fault.UNPLUG)
"""Faults drawn with ``fault_rate`` unless told otherwise; an unplug is only done on command."""


@dataclass(frozen=True, eq=False)
class SentFrame:
    """One request as the emulator served it."""

    index: int            # 0-based request number since start
    t: float              # seconds since start when the request arrived
    counts: np.ndarray    # the clean counts (int64, sensor-major), also when a fault spoiled the answer
    fault: Fault | None
    data: bytes           # exactly what was written back (b"" for silence and unplug)


def smooth_counts(ranges: Sequence[tuple[float, float]], seed: int = 0, period_s: tuple[float, float] = (4.0, 12.0)
                  ) -> CountsSource:
    """A slowly varying smooth signal inside each channel's [lo, hi]: the channels of one sensor
    move together (as bending shifts its colour) with a small per-channel offset."""
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(ranges, dtype=float).T
    n = lo.size
    periods = rng.uniform(*period_s, size=n)
    phases = rng.uniform(0, 2 * np.pi, size=n)
    mid, amp = (lo + hi) / 2, (hi - lo) * 0.4

    def counts(t: float) -> np.ndarray:
        return mid + amp * np.sin(2 * np.pi * t / periods + phases)

    return counts


class BoardEmulator(PtyEmulator[Fault]):
    """The 2018 sensor board (and optionally the actuator board) on a pty; see the module docstring."""

    thread_name = "board-emulator"

    def __init__(self, protocol: BoardProtocol | None = None, *, ranges: Sequence[tuple[float, float]] | None = None,
                 counts: CountsSource | None = None, link: str | os.PathLike | None = None, fault_rate: float = 0.0,
                 faults: Sequence[Fault] = RANDOM_FAULTS, seed: int = 0, baud_timing: bool = False,
                 reply_delay_s: float = 0.0, unplug_s: float = 1.0, actuator: bool = False,
                 history: int = 10_000, on_setpoint: Callable[[str, int], None] | None = None) -> None:
        self.protocol = p = protocol or BoardProtocol()
        if actuator and p.request in (b"A", b"P"):
            raise ValueError("the request byte collides with the actuator commands A and P")
        if ranges is None:
            ranges = [(1000.0, 9000.0)] * p.n_inputs
        if len(ranges) != p.n_inputs:
            raise ValueError(f"ranges needs {p.n_inputs} [lo, hi] pairs")
        super().__init__(link=link, prefix="softtwin-board-", name="board", fault_rate=fault_rate, faults=faults,
                         seed=seed, unplug_s=unplug_s)
        self.ranges = tuple((float(lo), float(hi)) for lo, hi in ranges)
        self._counts = counts or smooth_counts(self.ranges, seed)
        self.baud_timing = baud_timing
        self.reply_delay_s = reply_delay_s
        self.actuator = actuator
        self.on_setpoint = on_setpoint
        self.sent: deque[SentFrame] = deque(maxlen=history)
        self.requests = 0
        self.angle_deg: int | None = None
        self.pressure_setpoint: int | None = None
        self.commands: list[str] = []
        self._counts_failed = False
        self._cmd = bytearray()
        self._in_cmd = False

    @classmethod
    def from_profile(cls, profile, **kwargs) -> BoardEmulator:
        kwargs.setdefault("ranges", profile.sensors.range_counts)
        return cls(BoardProtocol.from_profile(profile), **kwargs)

    # --- control (any thread) ----------------------------------------------------------------------
    def leak(self) -> None:
        """Print `L` as the actuator board did when a bellow leaked; returns once written."""
        self._call(lambda: self._write(b"L" + self.protocol.line_ending))

    def set_counts(self, counts: CountsSource) -> None:
        """Swap the counts source (for example the virtual actuator's sensor model)."""
        self._counts = counts

    def clean_counts(self, t: float) -> np.ndarray:
        raw = np.asarray(self._counts(t), dtype=float).reshape(-1)
        if raw.size != self.protocol.n_inputs:
            raise ValueError(f"the counts source gave {raw.size} values, expected {self.protocol.n_inputs}")
        return np.clip(np.rint(np.nan_to_num(raw)), 0, self.protocol.max_count).astype(np.int64)

    # --- pty ---------------------------------------------------------------------------------------
    def _on_plug(self) -> None:
        self._cmd.clear()
        self._in_cmd = False

    def _on_bytes(self, data: bytes) -> None:
        for b in data:
            if self._master is None:  # an unplug fault: the rest of the input went with the pty
                break
            self._on_byte(b)

    def _write(self, data: bytes, start: float | None = None) -> bool:
        """Write (paced at the baud rate when baud_timing is on)."""
        if not self.baud_timing:
            return super()._write(data)
        t_next = start if start is not None else time.monotonic()
        for chunk in data.splitlines(keepends=True):
            t_next += len(chunk) * 10 / self.protocol.baud
            delay = t_next - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            if not super()._write(chunk):
                return False
        return True

    # --- firmware ----------------------------------------------------------------------------------
    def _on_byte(self, b: int) -> None:
        if self.actuator and (self._in_cmd or b in b"AP"):
            self._on_actuator_byte(b)
            return
        if bytes([b]) == self.protocol.request:
            self._answer()

    def _on_actuator_byte(self, b: int) -> None:
        if b in b"\r\n":
            cmd = self._cmd.decode("ascii", "replace")
            self._cmd.clear()
            self._in_cmd = False
            self._actuator_command(cmd)
            return
        if not self._in_cmd:
            self._in_cmd = True
            self._cmd.clear()
        self._cmd.append(b)
        if len(self._cmd) > 16:  # runaway: give up on it
            self._in_cmd = False
            self._actuator_command(self._cmd.decode("ascii", "replace"))
            self._cmd.clear()

    def _actuator_command(self, cmd: str) -> None:
        self.commands.append(cmd)
        kind, value = cmd[:1], cmd[1:]
        lo, hi = ANGLE_RANGE if kind == "A" else PRESSURE_RANGE
        if value.isdigit() and lo <= int(value) <= hi:
            if kind == "A":
                self.angle_deg = int(value)
            else:
                self.pressure_setpoint = int(value)
            if self.on_setpoint is not None:
                self.on_setpoint(kind, int(value))
            self._write(cmd.encode() + self.protocol.line_ending)
        else:
            self._write(b"?" + cmd.encode("ascii", "replace") + self.protocol.line_ending)

    def _answer(self) -> None:
        arrived = time.monotonic()
        start = arrived + (10 / self.protocol.baud if self.baud_timing else 0.0) + self.reply_delay_s
        t = arrived - self._t0
        try:
            counts = self.clean_counts(t)
        except Exception:  # noqa: BLE001 - a broken counts source must not kill the firmware thread
            if not self._counts_failed:
                log.exception("board emulator: the counts source failed; not answering")
            self._counts_failed = True
            self.requests += 1
            return
        fault = self._next_fault()
        p = self.protocol
        lines = [p.encode_line(row) for row in counts.reshape(p.sensors, p.n_channels)]
        data = self._spoil(lines, fault) if fault is not None else b"".join(lines)
        index = self.requests
        self.requests += 1
        if fault is not None:
            self.fault_counts[fault] += 1
        self.sent.append(SentFrame(index, t, counts, fault, data))
        if fault is Fault.UNPLUG:
            self._unplug_for(self.unplug_s)
            return
        if self.reply_delay_s and not self.baud_timing:
            time.sleep(self.reply_delay_s)
        self._write(data, start)

    def _spoil(self, lines: list[bytes], fault: Fault) -> bytes:
        p, rng = self.protocol, self._rng
        eol = p.line_ending
        k = int(rng.integers(len(lines)))
        body = lines[k][: -len(eol)]
        fields = body.split(b",")
        j = int(rng.integers(len(fields)))
        if fault is Fault.GARBAGE:
            noise_pool = np.r_[np.arange(0x00, 0x09), np.arange(0x80, 0x100)]
            noise = bytes(rng.choice(noise_pool, size=int(rng.integers(1, 9))).astype(np.uint8))
            at = int(rng.integers(len(body) + 1))
            lines[k] = body[:at] + noise + body[at:] + eol
        elif fault is Fault.PARTIAL_LINE:
            cut = int(rng.integers(1, max(2, len(body))))
            return b"".join(lines[:k]) + body[:cut]
        elif fault is Fault.FIELD_COUNT:
            if len(fields) >= 3 and rng.random() < 0.5:
                del fields[j]
            else:
                fields.insert(j, str(int(rng.integers(0, p.max_count + 1))).encode())
            lines[k] = b",".join(fields) + eol
        elif fault is Fault.NOT_A_NUMBER:
            tokens = [b"abc", b"12.5", b"", b"1e3", b"0x1f", b"nan", b"--", b"+12", b"1_000", b"12 34"]
            fields[j] = tokens[int(rng.integers(len(tokens)))]
            lines[k] = b",".join(fields) + eol
        elif fault is Fault.OUT_OF_RANGE:
            if rng.random() < 0.5:
                fields[j] = str(p.max_count + int(rng.integers(1, 100_000))).encode()
            else:
                fields[j] = b"-" + str(int(rng.integers(1, 1000))).encode()
            lines[k] = b",".join(fields) + eol
        elif fault is Fault.SILENCE or fault is Fault.UNPLUG:
            return b""
        elif fault is Fault.BOOT_MESSAGE:
            failed = sorted(rng.choice(p.sensors, size=int(rng.integers(1, p.sensors + 1)), replace=False))
            return b"".join(str(int(i)).encode() + eol for i in failed) + b"".join(lines)
        return b"".join(lines)
