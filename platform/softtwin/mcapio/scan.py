"""Tolerant scanning: the top-level records of an MCAP file one by one.

:class:`RecordScanner` stops cleanly, with a reason and an offset, at the first truncated or corrupt
record, which is what a crashed recorder leaves behind; :func:`open_mcap` refuses what is not MCAP
with a message for a person.
"""

from __future__ import annotations

import io
import struct
from pathlib import Path
from typing import BinaryIO, Iterator, NamedTuple

from mcap.opcode import Opcode
from mcap.records import Footer

from .records import MAGIC, RECORD_HEADER_SIZE, CorruptRecordError, RecordingError, opcode_name, parse_record

_KNOWN_OPCODES = {int(op) for op in Opcode}


def _describe_start(data: bytes) -> str:
    if not data:
        return "it is empty"
    if data.startswith(MAGIC[:5]) and data[5:6] != b"0":
        return f"it is MCAP version {data[5:6]!r}, not the supported version 0"
    head = data[:16]
    try:
        text = head.decode("utf-8")
        if text.isprintable() or all(c.isprintable() or c in "\r\n\t" for c in text):
            return f"it starts with the text {text[:16]!r} instead of the MCAP magic"
    except UnicodeDecodeError:
        pass
    return f"it starts with bytes {head[:8].hex(' ')} instead of the MCAP magic {MAGIC.hex(' ')}"


def open_mcap(path: str | Path) -> tuple[BinaryIO, int]:
    """Open an MCAP file for reading: ``(file positioned after the magic, size in bytes)``.

    Raises :class:`RecordingError` if the file is missing, unreadable, empty, too short or
    does not start with the MCAP magic.
    """
    p = Path(path)
    try:
        f = open(p, "rb")
    except FileNotFoundError:
        raise RecordingError(f"{p}: no such file") from None
    except IsADirectoryError:
        raise RecordingError(f"{p}: is a folder, not an MCAP file") from None
    except OSError as e:
        raise RecordingError(f"{p}: cannot open ({e.strerror or e})") from None
    try:
        size = f.seek(0, io.SEEK_END)
        f.seek(0)
        start = f.read(len(MAGIC))
    except OSError as e:
        f.close()
        raise RecordingError(f"{p}: cannot read ({e.strerror or e})") from None
    if start != MAGIC:
        f.close()
        if len(start) < len(MAGIC) and MAGIC.startswith(start) and start:
            raise RecordingError(f"{p}: not an MCAP file: only {size} bytes, shorter than the MCAP magic")
        raise RecordingError(f"{p}: not an MCAP file: {_describe_start(start)}")
    return f, size


class RawRecord(NamedTuple):
    """One top-level record: its offset in the file, opcode and body bytes."""

    offset: int
    opcode: int
    body: bytes

    @property
    def size(self) -> int:
        return RECORD_HEADER_SIZE + len(self.body)

    def raw(self) -> bytes:
        return struct.pack("<BQ", self.opcode, len(self.body)) + self.body


class RecordScanner:
    """Iterate over the top-level records of an MCAP file, stopping cleanly.

    The scanner checks only the framing: each record header must have a known opcode (or a
    private one, ``0x80``-``0xff``) and a length that fits in the rest of the file. It stops
    at the end of the file, at the Footer (checking the closing magic) or at the first
    implausible header, and then sets :attr:`stop_offset` (bytes of the file that could be
    framed), :attr:`stop_reason` (for a person) and :attr:`complete` (footer and closing
    magic present). Parsing a body, and deciding what to do with a corrupt one, is the
    caller's business: as long as the framing holds, the next record is still readable.
    """

    def __init__(self, f: BinaryIO, size: int, start: int = len(MAGIC)):
        self._f = f
        self.size = size
        self.start = start
        self.stop_offset = start
        self.stop_reason = ""
        self.complete = False
        self.footer: Footer | None = None

    def __iter__(self) -> Iterator[RawRecord]:
        f, size = self._f, self.size
        pos = self.start
        f.seek(pos)
        while True:
            self.stop_offset = pos
            left = size - pos
            if left == 0:
                self.stop_reason = "end of file without a footer (the writer did not finish the file)"
                return
            if left < RECORD_HEADER_SIZE:
                self.stop_reason = f"truncated record header at offset {pos} ({left} bytes left)"
                return
            head = f.read(RECORD_HEADER_SIZE)
            if len(head) != RECORD_HEADER_SIZE:
                self.stop_reason = f"read error at offset {pos}"
                return
            opcode, length = struct.unpack("<BQ", head)
            if opcode not in _KNOWN_OPCODES and opcode < 0x80:
                self.stop_reason = f"invalid record opcode 0x{opcode:02x} at offset {pos} (corrupt data)"
                return
            avail = left - RECORD_HEADER_SIZE
            if length > avail:
                self.stop_reason = (
                    f"truncated {opcode_name(opcode)} record at offset {pos} "
                    f"(needs {length} bytes, {avail} left)"
                )
                return
            body = f.read(length)
            if len(body) != length:
                self.stop_reason = f"read error at offset {pos}"
                return
            yield RawRecord(pos, opcode, body)
            pos += RECORD_HEADER_SIZE + length
            if opcode == Opcode.FOOTER:
                self.stop_offset = pos
                tail = f.read(len(MAGIC))
                if tail == MAGIC:
                    self.stop_offset = pos + len(MAGIC)
                    self.complete = True
                    self.stop_reason = "complete (footer and closing magic present)"
                    try:
                        self.footer = parse_record(Opcode.FOOTER, body)
                    except CorruptRecordError:
                        pass
                else:
                    self.stop_reason = f"footer at offset {pos - RECORD_HEADER_SIZE - length} without the closing magic"
                return
