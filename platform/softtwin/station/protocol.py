r"""Pure codec of the pressure-station serial protocol: bytes in, typed messages or typed errors out.

Line format (ASCII, 115200 baud 8N1 by default), NMEA-like::

    $<BODY>*<HH>\r\n

``BODY`` is comma-separated fields, ``HH`` two upper-case hex digits: the XOR of every byte of
``BODY`` (between ``$`` and ``*``). A line is at most :data:`MAX_LINE_BYTES` bytes including the
line ending; the receiver accepts ``\n`` or ``\r\n`` and ignores empty lines. Every command gets
exactly one answer line, so the host can run a synchronous request/answer loop.

Host -> board:

=============================  ==========================================================
``$REF,<bar>*HH``              set the reference pressure (bar, 0 <= p <= :data:`MAX_REFERENCE_BAR`),
                               closed loop (PI); answer ``$ACK,REF,<bar>*HH``
``$DUT,<duty>*HH``             open loop: hold the valve duty (0 <= d <= 0.7, the valve limit), the
                               controller off until the next ``REF``; answer ``$ACK,DUT,<duty>*HH``
``$SMP*HH``                    request the current sample; answer ``$SMP,...`` below
=============================  ==========================================================

Board -> host:

``$SMP,<counter>,<board_time_s>,<pressure_bar>,<strain_v>,<valve_duty>,<reference_bar>*HH``
    ``counter`` counts answered sample requests (0-based, so a gap means a lost answer),
    ``board_time_s`` the board's clock (seconds since power-up, ms resolution), pressure and strain
    the 100 Hz low-passed readings, ``valve_duty`` the duty now applied (0-1), ``reference_bar``
    the reference the board is using (NaN written as ``nan`` in open loop).
``$ACK,<REF|DUT>,<value>*HH``   a command taken.
``$ERR,<code>*HH``              a command refused; the code is the :class:`Fault` value (``checksum``, ``syntax``, ...).

A sample answer is ~52 bytes: 4.5 ms on the wire at 115200 baud, the request 0.7 ms, so a 10 Hz
loop uses ~5 % of the line.

Nothing here does I/O and nothing raises on bad input: :func:`parse_board_line` and
:func:`parse_host_line` return a message or a :class:`ProtocolError` with its :class:`Fault`;
:class:`LineSplitter` cuts a byte stream into lines and reports overlong lines and non-ASCII bytes.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

DEFAULT_BAUD = 115200
MAX_LINE_BYTES = 96
MAX_REFERENCE_BAR = 2.5
MAX_DUTY = 0.7
_RAW_IN_ERROR = 48


class Fault(enum.Enum):
    """Why a line was refused; the value is the counter name."""

    GARBAGE = "garbage"            # non-ASCII bytes or no ``$`` at the start
    OVERLONG = "overlong"          # more than MAX_LINE_BYTES before a line ending
    CHECKSUM = "checksum"          # missing or wrong ``*HH``
    SYNTAX = "syntax"              # wrong field count or a field that is not a number
    UNKNOWN = "unknown"            # a well-formed line of an unknown kind
    RANGE = "range"                # a number outside its valid range
    BOARD_ERROR = "board_error"    # the board answered ``$ERR``


@dataclass(frozen=True)
class ProtocolError:
    fault: Fault
    detail: str
    raw: bytes = b""

    def __str__(self) -> str:
        return f"{self.fault.value}: {self.detail}"


@dataclass(frozen=True)
class SetReference:
    reference_bar: float


@dataclass(frozen=True)
class SetDuty:
    duty: float


@dataclass(frozen=True)
class SampleRequest:
    pass


@dataclass(frozen=True)
class Sample:
    counter: int
    board_time_s: float
    pressure_bar: float
    strain_v: float
    valve_duty: float
    reference_bar: float   # NaN in open loop


@dataclass(frozen=True)
class Ack:
    command: str   # "REF" or "DUT"
    value: float


@dataclass(frozen=True)
class BoardRefusal:
    code: str


HostMessage = SetReference | SetDuty | SampleRequest
BoardMessage = Sample | Ack | BoardRefusal


def checksum(body: bytes) -> int:
    value = 0
    for b in body:
        value ^= b
    return value


def frame(body: str) -> bytes:
    raw = body.encode("ascii")
    return b"$" + raw + b"*%02X\r\n" % checksum(raw)


def _fmt(value: float, digits: int) -> str:
    return "nan" if math.isnan(value) else f"{value:.{digits}f}"


def encode_reference(reference_bar: float) -> bytes:
    return frame(f"REF,{_fmt(reference_bar, 3)}")


def encode_duty(duty: float) -> bytes:
    return frame(f"DUT,{_fmt(duty, 4)}")


def encode_sample_request() -> bytes:
    return frame("SMP")


def encode_sample(s: Sample) -> bytes:
    return frame(f"SMP,{s.counter},{s.board_time_s:.3f},{_fmt(s.pressure_bar, 3)},{_fmt(s.strain_v, 4)},"
                 f"{_fmt(s.valve_duty, 4)},{_fmt(s.reference_bar, 3)}")


def encode_ack(a: Ack) -> bytes:
    return frame(f"ACK,{a.command},{_fmt(a.value, 4 if a.command == 'DUT' else 3)}")


def encode_refusal(code: str) -> bytes:
    return frame(f"ERR,{code}")


def _short(raw: bytes) -> bytes:
    return raw[:_RAW_IN_ERROR]


def unframe(line: bytes) -> list[str] | ProtocolError:
    """The fields of one line (without its line ending), or why it is not a valid line."""
    line = line.rstrip(b"\r\n")
    if len(line) + 2 > MAX_LINE_BYTES:
        return ProtocolError(Fault.OVERLONG, f"{len(line)} bytes, at most {MAX_LINE_BYTES - 2}", _short(line))
    if any(b < 0x20 or b > 0x7E for b in line):
        return ProtocolError(Fault.GARBAGE, "bytes that are not printable ASCII", _short(line))
    if not line.startswith(b"$"):
        return ProtocolError(Fault.GARBAGE, "a line must start with '$'", _short(line))
    star = line.rfind(b"*")
    if star < 0 or len(line) - star != 3:
        return ProtocolError(Fault.CHECKSUM, "no '*HH' checksum at the end", _short(line))
    body, given = line[1:star], line[star + 1:]
    try:
        value = int(given, 16)
    except ValueError:
        return ProtocolError(Fault.CHECKSUM, f"checksum {given!r} is not hex", _short(line))
    if value != checksum(body):
        return ProtocolError(Fault.CHECKSUM, f"checksum {value:02X}, computed {checksum(body):02X}", _short(line))
    return body.decode("ascii").split(",")


def _number(text: str) -> float | None:
    if text == "nan":
        return math.nan
    try:
        v = float(text)
    except ValueError:
        return None
    return v if math.isfinite(v) else None


def parse_host_line(line: bytes) -> HostMessage | ProtocolError:
    """What the firmware does with one line from the host."""
    fields = unframe(line)
    if isinstance(fields, ProtocolError):
        return fields
    kind, args = fields[0], fields[1:]
    if kind == "SMP":
        return SampleRequest() if not args else ProtocolError(Fault.SYNTAX, "SMP takes no field", _short(line))
    if kind in ("REF", "DUT"):
        if len(args) != 1:
            return ProtocolError(Fault.SYNTAX, f"{kind} takes one field, got {len(args)}", _short(line))
        v = _number(args[0])
        if v is None or math.isnan(v):
            return ProtocolError(Fault.SYNTAX, f"{kind} value {args[0]!r} is not a number", _short(line))
        hi = MAX_REFERENCE_BAR if kind == "REF" else MAX_DUTY
        if not 0.0 <= v <= hi:
            return ProtocolError(Fault.RANGE, f"{kind} {v} outside [0, {hi}]", _short(line))
        return SetReference(v) if kind == "REF" else SetDuty(v)
    return ProtocolError(Fault.UNKNOWN, f"unknown command {kind!r}", _short(line))


def parse_board_line(line: bytes) -> BoardMessage | ProtocolError:
    """What the host does with one line from the board."""
    fields = unframe(line)
    if isinstance(fields, ProtocolError):
        return fields
    kind, args = fields[0], fields[1:]
    if kind == "SMP":
        if len(args) != 6:
            return ProtocolError(Fault.SYNTAX, f"SMP has 6 fields, got {len(args)}", _short(line))
        if not args[0].isdigit():
            return ProtocolError(Fault.SYNTAX, f"counter {args[0]!r} is not an unsigned integer", _short(line))
        values = [_number(a) for a in args[1:]]
        if any(v is None for v in values):
            return ProtocolError(Fault.SYNTAX, "SMP has a field that is not a number", _short(line))
        t, p, s, d, r = values  # type: ignore[misc]
        if math.isnan(t) or t < 0 or not (0.0 <= d <= 1.0) or math.isnan(p) or math.isnan(s):
            return ProtocolError(Fault.RANGE, "SMP time, pressure, strain or duty out of range", _short(line))
        return Sample(int(args[0]), t, p, s, d, r)
    if kind == "ACK":
        if len(args) != 2 or args[0] not in ("REF", "DUT") or _number(args[1]) is None:
            return ProtocolError(Fault.SYNTAX, "ACK needs REF|DUT and a number", _short(line))
        return Ack(args[0], float(_number(args[1])))  # type: ignore[arg-type]
    if kind == "ERR":
        return BoardRefusal(",".join(args) or "?")
    return ProtocolError(Fault.UNKNOWN, f"unknown answer {kind!r}", _short(line))


class LineSplitter:
    r"""Cuts a byte stream into lines (``\n``-terminated, ``\r`` stripped by the parsers).

    An overlong line is dropped up to its end and reported once as ``ProtocolError(OVERLONG)``;
    empty lines are skipped. ``feed`` returns the complete lines and errors in arrival order.
    """

    def __init__(self, max_line_bytes: int = MAX_LINE_BYTES) -> None:
        self.max_line_bytes = max_line_bytes
        self._buf = bytearray()
        self._discarding = False

    @property
    def pending(self) -> bytes:
        """Bytes of an incomplete line (a line cut off when the stream stops)."""
        return bytes(self._buf)

    def clear(self) -> None:
        self._buf.clear()
        self._discarding = False

    def feed(self, data: bytes) -> list[bytes | ProtocolError]:
        out: list[bytes | ProtocolError] = []
        start = 0
        while start < len(data):
            nl = data.find(b"\n", start)
            chunk = data[start:] if nl < 0 else data[start:nl]
            if not self._discarding:
                self._buf += chunk
                if len(self._buf) + 1 > self.max_line_bytes:
                    out.append(ProtocolError(Fault.OVERLONG, f"line longer than {self.max_line_bytes} bytes",
                                             _short(bytes(self._buf))))
                    self._buf.clear()
                    self._discarding = True
            if nl < 0:
                break
            if self._discarding:
                self._discarding = False
            elif self._buf.strip(b"\r"):
                out.append(bytes(self._buf))
            self._buf.clear()
            start = nl + 1
        return out
