r"""Pure parsing of the 2018 sensor board protocol: bytes in, a frame or a typed error out.

The protocol (see ``shared/data/softgripper-2018/PROVENANCE.md``): the host writes one request
byte (``a``); the board reads its ``count`` sensors and answers ``count`` lines, one per sensor,
each ``R,G,B,C`` as unsigned 16-bit decimal integers, ending with CR LF. A sensor that fails to
start prints its index alone on a line at boot. Request byte, line ending, timeout and the largest
valid count come from the profile's :class:`~softtwin.profiles.profile.SerialSpec`; the number of
sensors and channels from its :class:`~softtwin.profiles.profile.SensorSpec`.

Nothing here does I/O and nothing here raises on bad input: :func:`parse_response` returns a
:class:`Frame` (float64 counts, sensor-major: s0.r, s0.g, s0.b, s0.c, s1.r, ...) or a
:class:`FrameError` whose :class:`Reason` says what went wrong.

Timing at 9600 baud (8N1, 10 bits on the wire per byte): a typical line of the bellows finger
such as ``1599,3279,4432,9577\r\n`` is 21 bytes, a frame of 4 lines 84 bytes plus the request
byte, so ``85 x 10 / 9600 = 88.5 ms`` per frame: at most **~11 frames/s**; the longest possible
frame (``65535,65535,65535,65535\r\n`` x 4 + 1 = 101 bytes) takes 105 ms, ~9.5 frames/s. The
profile's 100 Hz sensor rate needs at least ``85 x 10 x 100 = 85 000`` bit/s, i.e. 115200 baud
(~135 frames/s). :meth:`BoardProtocol.max_frame_rate_hz` computes this for any profile.
"""

from __future__ import annotations

import enum
import re
from dataclasses import dataclass
from typing import TYPE_CHECKING, Sequence

import numpy as np

if TYPE_CHECKING:
    from softtwin.profiles.profile import RobotProfile, SensorSpec, SerialSpec

BITS_PER_BYTE = 10  # 8N1: start bit, 8 data bits, stop bit
_WHITESPACE = b" \t"
_NOT_PRINTABLE = re.compile(rb"[^\x20-\x7e]")
_MAX_RAW_IN_ERROR = 64


class Reason(enum.Enum):
    """Why a frame was dropped. The value is the counter name in :class:`~softtwin.acquisition.board.BoardCounters`."""

    GARBAGE = "garbage"              # a byte that is not printable ASCII (line noise, wrong baud, NUL at plug-in)
    PARTIAL_LINE = "partial_line"    # a line cut off: bytes without a line ending when the answer stopped
    FIELD_COUNT = "field_count"      # a complete line with the wrong number of comma-separated fields
    NOT_A_NUMBER = "not_a_number"    # a field that is not a decimal integer (``abc``, ``12.5``, empty)
    OUT_OF_RANGE = "out_of_range"    # a negative count or one above ``SerialSpec.max_count``
    TIMEOUT = "timeout"              # fewer than ``count`` complete lines within ``SerialSpec.timeout_s``
    BOOT_MESSAGE = "boot_message"    # a sensor index alone on a line: the board (re)booted and that sensor failed
    DEVICE_GONE = "device_gone"      # the port is closed, unplugged or cannot be opened


@dataclass(frozen=True, eq=False)
class Frame:
    """One good answer: ``counts`` holds ``sensors x n_channels`` float64 values, sensor-major."""

    counts: np.ndarray
    n_channels: int
    stamp_ns: int = 0  # acquisition time (wall clock, ns) when the request was written; 0 from the pure parser

    def per_sensor(self) -> np.ndarray:
        """The counts as a (sensors, channels) view."""
        return self.counts.reshape(-1, self.n_channels)


@dataclass(frozen=True)
class FrameError:
    """A dropped frame: the reason, a human-readable detail, the 0-based line it was found on (or None)."""

    reason: Reason
    detail: str
    line: int | None = None
    raw: bytes = b""  # the offending line (or buffer), truncated to 64 bytes
    stamp_ns: int = 0

    def __str__(self) -> str:
        where = f" (line {self.line})" if self.line is not None else ""
        return f"{self.reason.value}{where}: {self.detail}"


@dataclass(frozen=True)
class BoardProtocol:
    """Everything needed to talk to one sensor board, from the profile's SerialSpec and SensorSpec."""

    sensors: int = 4
    channels: tuple[str, ...] = ("r", "g", "b", "c")
    request: bytes = b"a"
    line_ending: bytes = b"\r\n"
    max_count: int = 65535
    baud: int = 9600
    timeout_s: float = 1.0

    def __post_init__(self) -> None:
        if self.sensors < 1 or not self.channels:
            raise ValueError("a board needs at least one sensor and one channel")
        if len(self.request) != 1:
            raise ValueError("the request must be exactly one byte")
        if not self.line_ending or self.line_ending.strip(b"\r\n"):
            raise ValueError("the line ending must be made of CR and LF bytes")
        if self.max_count < 0 or self.baud <= 0 or self.timeout_s <= 0:
            raise ValueError("max_count must be >= 0, baud and timeout_s positive")

    @classmethod
    def from_specs(cls, serial: SerialSpec, sensors: SensorSpec) -> BoardProtocol:
        return cls(sensors=sensors.count, channels=tuple(sensors.channels), request=serial.request.encode(),
                   line_ending=serial.line_ending.encode(), max_count=serial.max_count, baud=serial.baud,
                   timeout_s=serial.timeout_s)

    @classmethod
    def from_profile(cls, profile: RobotProfile) -> BoardProtocol:
        return cls.from_specs(profile.serial, profile.sensors)

    @property
    def n_channels(self) -> int:
        return len(self.channels)

    @property
    def n_inputs(self) -> int:
        return self.sensors * self.n_channels

    # --- timing -------------------------------------------------------------------------------
    def line_bytes(self, counts: Sequence[float] | None = None) -> int:
        """Bytes of one line: of the given counts, or of the longest possible line."""
        if counts is None:
            digits = len(str(self.max_count)) * self.n_channels
        else:
            digits = sum(len(str(int(v))) for v in counts)
        return digits + (self.n_channels - 1) + len(self.line_ending)

    def frame_bytes(self, counts: Sequence[float] | None = None) -> int:
        """Bytes on the wire for one frame, request byte included (longest case without counts)."""
        if counts is None:
            return 1 + self.sensors * self.line_bytes()
        flat = np.asarray(counts, dtype=float).reshape(self.sensors, self.n_channels)
        return 1 + sum(self.line_bytes(row) for row in flat)

    def frame_time_s(self, counts: Sequence[float] | None = None) -> float:
        """Wire time of one frame: ``frame_bytes x 10 bits / baud`` (8N1)."""
        return self.frame_bytes(counts) * BITS_PER_BYTE / self.baud

    def max_frame_rate_hz(self, counts: Sequence[float] | None = None) -> float:
        """The most frames per second the line can carry (sensor conversion time not included)."""
        return 1.0 / self.frame_time_s(counts)

    # --- encoding (the emulator's side) --------------------------------------------------------
    def encode_line(self, values: Sequence[int]) -> bytes:
        return b",".join(str(int(v)).encode() for v in values) + self.line_ending

    def encode_frame(self, counts: Sequence[float]) -> bytes:
        flat = np.asarray(counts).reshape(self.sensors, self.n_channels)
        return b"".join(self.encode_line(row) for row in flat)

    def parse(self, data: bytes, stamp_ns: int = 0) -> Frame | FrameError:
        return parse_response(data, self, stamp_ns)


def _clip(raw: bytes | bytearray) -> bytes:
    return bytes(raw[:_MAX_RAW_IN_ERROR])


def _is_garbage(line: bytes) -> int:
    """Index of the first byte that is not printable ASCII, or -1."""
    m = _NOT_PRINTABLE.search(line)
    return -1 if m is None else m.start()


def parse_line(line: bytes, proto: BoardProtocol, index: int = 0) -> np.ndarray | FrameError:
    """One line without its line ending -> ``n_channels`` float64 counts, or a FrameError.

    Checked in this order, the first problem wins: garbage bytes, a boot message (one integer
    smaller than the sensor count, when a line should have more than one field), field count,
    non-numbers, range. Spaces and tabs around fields are tolerated, and a stray CR before a
    bare-LF line ending; ``+``, ``_``, decimals and exponents are not numbers in this protocol.
    """
    if proto.line_ending == b"\n" and line.endswith(b"\r"):
        line = line[:-1]
    bad = _is_garbage(line)
    if bad >= 0:
        hint = " (a lone CR or LF: is the profile's line ending right?)" if line[bad] in b"\r\n" else ""
        return FrameError(Reason.GARBAGE, f"byte 0x{line[bad]:02x} at column {bad} is not printable ASCII{hint}",
                          index, _clip(line))
    fields = [f.strip(_WHITESPACE) for f in line.split(b",")]
    n = proto.n_channels
    if len(fields) == 1 and n > 1 and fields[0].isdigit() and len(fields[0]) <= 6 and int(fields[0]) < proto.sensors:
        return FrameError(Reason.BOOT_MESSAGE, f"sensor {int(fields[0])} failed to start (the board rebooted)",
                          index, _clip(line))
    if len(fields) != n:
        what = "empty line" if line.strip(_WHITESPACE) == b"" else f"{len(fields)} fields"
        return FrameError(Reason.FIELD_COUNT, f"{what}, expected {n}", index, _clip(line))
    out = np.empty(n, dtype=np.float64)
    limit_digits = len(str(proto.max_count))
    for j, f in enumerate(fields):
        negative = f.startswith(b"-")
        digits = f[1:] if negative else f
        if not digits.isdigit():  # bytes.isdigit is ASCII-only; also rejects b""
            return FrameError(Reason.NOT_A_NUMBER, f"field {j} {f[:16]!r} is not a decimal integer",
                              index, _clip(line))
        significant = digits.lstrip(b"0")
        if negative and significant:
            return FrameError(Reason.OUT_OF_RANGE, f"field {j} is negative ({f[:16].decode()})", index, _clip(line))
        if len(significant) > limit_digits or (significant and int(significant) > proto.max_count):
            return FrameError(Reason.OUT_OF_RANGE, f"field {j} = {f[:16].decode()} exceeds {proto.max_count}",
                              index, _clip(line))
        out[j] = int(significant) if significant else 0
    return out


def parse_response(data: bytes | bytearray, proto: BoardProtocol, stamp_ns: int = 0) -> Frame | FrameError:
    """Everything received for one request -> a Frame or a FrameError; never raises.

    The first ``sensors`` complete lines make the frame; bytes after them (a late boot message,
    noise) are ignored here, the reader discards them before its next request. With fewer
    complete lines, a bad complete line is reported first, then a cut-off tail as PARTIAL_LINE,
    then TIMEOUT.
    """
    data = bytes(data)
    parts = data.split(proto.line_ending)
    complete, tail = parts[:-1], parts[-1]
    need = proto.sensors
    rows = []
    for i, line in enumerate(complete[:need]):
        parsed = parse_line(line, proto, i)
        if isinstance(parsed, FrameError):
            return FrameError(parsed.reason, parsed.detail, parsed.line, parsed.raw, stamp_ns)
        rows.append(parsed)
    if len(rows) == need:
        return Frame(np.concatenate(rows), proto.n_channels, stamp_ns)
    got = len(rows)
    if tail:
        cut = tail[:-1] if tail.endswith(proto.line_ending[:1]) else tail  # half a CR LF may have arrived
        bad = _is_garbage(cut)
        if bad >= 0:
            hint = " (a CR or LF that is not the profile's line ending)" if cut[bad] in b"\r\n" else ""
            return FrameError(Reason.GARBAGE, f"unterminated line {got} has byte 0x{cut[bad]:02x} at column {bad}"
                              f"{hint}", got, _clip(tail), stamp_ns)
        return FrameError(Reason.PARTIAL_LINE, f"line {got} cut off after {len(tail)} bytes ({got} of {need} "
                          "complete lines)", got, _clip(tail), stamp_ns)
    if not data:
        return FrameError(Reason.TIMEOUT, f"no answer within {proto.timeout_s:g} s", None, b"", stamp_ns)
    return FrameError(Reason.TIMEOUT, f"{got} of {need} lines within {proto.timeout_s:g} s", got, b"", stamp_ns)
