"""MCAP framing constants, the exceptions of the file tools and opcode names.

The bottom layer of :mod:`softtwin.tools`: the scanner, the parsers, the summary reader,
info and recover all need the magic, the record header size or one of these exceptions,
and this module needs nothing from them.
"""

from __future__ import annotations

import struct

from mcap.opcode import Opcode

MAGIC = b"\x89MCAP0\r\n"
RECORD_HEADER_SIZE = 9  # opcode (1) + length (8)
RECORD_HEAD = struct.Struct("<BQ")
FOOTER_RECORD_SIZE = RECORD_HEADER_SIZE + 8 + 8 + 4
#: Topics of the companion channels that carry per-message attachments.
ATTACHMENT_TOPIC_PREFIX = "softtwin.attachment/"


class RecordingError(Exception):
    """A recording the tools cannot use; the message says what is wrong, for a person."""


class OutputExistsError(RecordingError, FileExistsError):
    """The output file of a tool already exists (the tools never overwrite)."""


class CorruptRecord(ValueError):
    """A record (or chunk) whose bytes do not parse; the message says why."""


def opcode_name(opcode: int) -> str:
    try:
        return Opcode(opcode).name.title().replace("_", "")
    except ValueError:
        return f"opcode 0x{opcode:02x}"
