"""The pressure-station firmware: a pure core in simulated time, and its emulator on a pseudo-terminal.

:class:`StationFirmware` is the board's program without any I/O: a 1 kHz loop (``tick``) that
steps the plant, reads pressure and strain, low-passes both (Tustin, 100 Hz), and every 20 ms runs
the PI controller (50 Hz) on the filtered pressure to set the valve duty (0-70 %). ``handle(line)``
answers one protocol line (see :mod:`softtwin.station.protocol`). Tests drive it in simulated time,
so rise times are measured without a wall clock.

:class:`StationEmulator` serves that core on a pty (:class:`~softtwin.serialio.emulator.PtyEmulator`, shared with
the sensor board's emulator):

    emu = StationEmulator(link="/tmp/station").start()
    client = StationClient(emu.path)            # opens it like real hardware
    emu.inject(Fault.GARBAGE)                   # the next answer carries line noise
    emu.stop_answering(); emu.resume()          # a board that hangs, and comes back
    emu.unplug(1.0)                             # the device vanishes for a second

or from a shell until Ctrl-C: ``softtwin emulate-station --link /tmp/station``.

A thread keeps simulated time in step with the monotonic clock: it sleeps in ``select`` and, when
woken by a byte or every ``batch_s``, runs the ticks that are due (so the loop costs ~25 us per
simulated ms, 2-3 % of a core, and never more than one batch behind). The true plant state at every
answered sample request is kept by sample counter (:meth:`StationEmulator.truth_for`), which is how
an emulated session pairs the camera frame and ``truth/radius`` exactly with the sample.

Faults (:class:`Fault`), queued with :meth:`StationEmulator.inject` or drawn per answer with
``fault_rate``: garbage bytes before the answer, a corrupted character (the checksum catches it), a
line cut off, an overlong line of junk, silence for one request. ``stop_answering`` makes the board
read and ignore everything (a hung firmware) until ``resume``.
"""

from __future__ import annotations

import enum
import logging
import math
import os
import time
from collections import Counter, OrderedDict
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from softtwin.errors import ConfigError
from softtwin.serialio.emulator import PtyEmulator
from softtwin.station import protocol as proto
from softtwin.station.filters import LowPass, LowPassConfig, PIConfig, PIController
from softtwin.station.plant import Plant, PlantConfig, PlantState

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class FirmwareConfig:
    loop_hz: float = 1000.0
    lowpass: LowPassConfig = field(default_factory=LowPassConfig)
    pi: PIConfig = field(default_factory=PIConfig)
    plant: PlantConfig = field(default_factory=PlantConfig)

    def __post_init__(self) -> None:
        if not (self.loop_hz > 0 and math.isfinite(self.loop_hz)):
            raise ConfigError(f"loop_hz must be positive, got {self.loop_hz!r}")
        ratio = self.loop_hz / self.pi.rate_hz
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ConfigError(f"the controller rate {self.pi.rate_hz} Hz must divide the loop rate {self.loop_hz} Hz")
        if abs(self.lowpass.period_s * self.loop_hz - 1.0) > 1e-9:
            raise ConfigError("the low-pass period must be the loop period")


class StationFirmware:
    """The board program in simulated time (pure; see the module docstring)."""

    def __init__(self, config: FirmwareConfig | None = None, plant: Plant | None = None) -> None:
        self.config = c = config or FirmwareConfig()
        self.plant = plant or Plant(c.plant)
        self.pressure_filter = LowPass(c.lowpass)
        self.strain_filter = LowPass(c.lowpass, initial=self.plant.state().strain_v)
        self.controller = PIController(c.pi)
        self.dt_s = 1.0 / c.loop_hz
        self._control_every = int(round(c.loop_hz / c.pi.rate_hz))
        self.ticks = 0
        self.reference_bar = 0.0
        self.open_loop_duty: float | None = None  # set by DUT: the controller is off
        self.duty = 0.0
        self.pressure_bar = 0.0  # filtered
        self.strain_v = self.strain_filter.y_prev
        self.samples = 0
        self.refused: Counter[str] = Counter()

    @property
    def board_time_s(self) -> float:
        return self.ticks / self.config.loop_hz

    def tick(self) -> None:
        """One pass of the 1 kHz loop: plant, ADC, filters, and the controller every 20 ms."""
        self.plant.step(self.duty, self.dt_s)
        raw_p, raw_s = self.plant.measure(self.dt_s)
        self.pressure_bar = self.pressure_filter.step(raw_p)
        self.strain_v = self.strain_filter.step(raw_s)
        self.ticks += 1
        if self.ticks % self._control_every == 0:
            if self.open_loop_duty is None:
                self.duty = self.controller.step(self.reference_bar, self.pressure_bar)
            else:
                self.duty = self.open_loop_duty

    def run_for(self, seconds: float) -> None:
        for _ in range(int(round(seconds * self.config.loop_hz))):
            self.tick()

    def set_reference(self, reference_bar: float) -> None:
        if self.open_loop_duty is not None:
            self.controller.reset()
        self.open_loop_duty = None
        self.reference_bar = float(reference_bar)

    def set_duty(self, duty: float) -> None:
        self.open_loop_duty = float(duty)

    def truth(self) -> PlantState:
        return self.plant.state()

    def sample(self) -> proto.Sample:
        """The answer to a sample request now (counts it)."""
        s = proto.Sample(counter=self.samples, board_time_s=round(self.board_time_s, 3),
                         pressure_bar=self.pressure_bar, strain_v=self.strain_v, valve_duty=self.duty,
                         reference_bar=math.nan if self.open_loop_duty is not None else self.reference_bar)
        self.samples += 1
        return s

    def handle(self, line: bytes) -> tuple[bytes, proto.Sample | None]:
        """The answer line to one host line, and the sample when it was a sample request."""
        msg = proto.parse_host_line(line)
        if isinstance(msg, proto.ProtocolError):
            self.refused[msg.fault.value] += 1
            return proto.encode_refusal(msg.fault.value), None
        if isinstance(msg, proto.SampleRequest):
            s = self.sample()
            return proto.encode_sample(s), s
        if isinstance(msg, proto.SetReference):
            self.set_reference(msg.reference_bar)
            return proto.encode_ack(proto.Ack("REF", msg.reference_bar)), None
        self.set_duty(msg.duty)
        return proto.encode_ack(proto.Ack("DUT", msg.duty)), None


class Fault(enum.Enum):
    GARBAGE = "garbage"      # random non-ASCII bytes, then the answer
    CORRUPT = "corrupt"      # one character of the answer changed: a checksum error
    PARTIAL = "partial"      # the answer cut off without its line ending
    OVERLONG = "overlong"    # a long line of junk instead of the answer
    SILENCE = "silence"      # no answer to this request


class StationEmulator(PtyEmulator[Fault]):
    """:class:`StationFirmware` on a pty in real time; see the module docstring."""

    thread_name = "station-emulator"

    def __init__(self, firmware: StationFirmware | None = None, *, link: str | os.PathLike | None = None,
                 fault_rate: float = 0.0, faults: tuple[Fault, ...] = tuple(Fault), seed: int = 0,
                 batch_s: float = 0.002, truth_history: int = 100_000,
                 on_sample: Callable[[int, PlantState], None] | None = None) -> None:
        if not 0 < batch_s <= 0.1:
            raise ValueError("batch_s must be in (0, 0.1]")
        super().__init__(link=link, prefix="softtwin-station-", name="station", fault_rate=fault_rate,
                         faults=faults, seed=seed, poll_s=batch_s)
        self.firmware = firmware or StationFirmware()
        self.batch_s = batch_s
        self.on_sample = on_sample
        self.requests = 0
        self.ignored_lines = 0
        self.behind_ticks = 0  # ticks skipped because the thread fell far behind (a stalled process)
        self._truth: OrderedDict[int, PlantState] = OrderedDict()
        self._truth_history = truth_history
        self._answering = True
        self._splitter = proto.LineSplitter()

    # --- control (any thread) ----------------------------------------------------------------------
    def stop_answering(self) -> None:
        """The firmware hangs: bytes are read and ignored until :meth:`resume`."""
        self._answering = False

    def resume(self) -> None:
        self._answering = True

    def truth_for(self, counter: int) -> PlantState | None:
        """The true plant state when the sample with this counter was taken (None if unknown)."""
        with self._lock:
            return self._truth.get(counter)

    # --- the firmware thread -----------------------------------------------------------------------
    def _advance(self) -> None:
        """Run the ticks that are due by the monotonic clock."""
        fw = self.firmware
        due = int((time.monotonic() - self._t0) * fw.config.loop_hz)
        behind = due - fw.ticks
        if behind > fw.config.loop_hz:  # more than 1 s behind (a stopped process): jump, do not spin
            skip = behind - int(fw.config.loop_hz)
            self.behind_ticks += skip
            self._t0 += skip / fw.config.loop_hz
            due -= skip
        while fw.ticks < due:
            fw.tick()

    def _on_plug(self) -> None:
        self._splitter.clear()

    def _on_bytes(self, data: bytes) -> None:
        for item in self._splitter.feed(data):
            if not self._answering:
                self.ignored_lines += 1
                continue
            if isinstance(item, proto.ProtocolError):
                self._write(proto.encode_refusal(item.fault.value))
                continue
            self._answer(item)

    def _answer(self, line: bytes) -> None:
        fw = self.firmware
        answer, sample = fw.handle(line)
        self.requests += 1
        if sample is not None:
            with self._lock:
                self._truth[sample.counter] = fw.truth()
                while len(self._truth) > self._truth_history:
                    self._truth.popitem(last=False)
            if self.on_sample is not None:  # before the answer is written, so the truth is there first
                self.on_sample(sample.counter, self._truth[sample.counter])
        fault = self._next_fault()
        if fault is not None:
            self.fault_counts[fault] += 1
            answer = self._spoil(answer, fault)
        self._write(answer)

    def _spoil(self, answer: bytes, fault: Fault) -> bytes:
        rng = self._rng
        if fault is Fault.GARBAGE:
            noise = bytes(rng.integers(0x80, 0x100, size=int(rng.integers(1, 12))).astype(np.uint8))
            return noise + answer
        if fault is Fault.CORRUPT:
            body_end = answer.index(b"*")
            i = int(rng.integers(1, body_end))
            bad = bytearray(answer)
            bad[i] = ord("7") if bad[i] != ord("7") else ord("3")
            return bytes(bad)
        if fault is Fault.PARTIAL:
            return answer[: int(rng.integers(1, len(answer) - 2))]
        if fault is Fault.OVERLONG:
            return b"$" + b"X" * (proto.MAX_LINE_BYTES * 2) + b"\r\n"
        return b""
