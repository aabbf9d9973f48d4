"""The summary section of a finalized MCAP file, read without a full scan.

``softtwin info`` describes a finalized file from it (statistics, chunk, attachment and metadata
indexes, plus the message indexes that give exact first and last times per channel).
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass
from typing import BinaryIO

from mcap.opcode import Opcode
from mcap.records import AttachmentIndex, Channel, ChunkIndex, Footer, MessageIndex, MetadataIndex, Schema, Statistics
from mcap.summary import Summary

from .records import FOOTER_RECORD_SIZE, MAGIC, RECORD_HEADER_SIZE, CorruptRecordError, opcode_name, parse_record


@dataclass
class SummaryResult:
    summary: Summary | None
    footer: Footer | None
    #: the file ends with a valid footer and the closing magic
    finalized: bool
    #: why there is no usable summary ("" when there is one)
    reason: str


def read_summary(f: BinaryIO, size: int) -> SummaryResult:
    """Read the footer and the summary section; never raises for a bad file."""
    min_size = len(MAGIC) + FOOTER_RECORD_SIZE + len(MAGIC)
    if size < min_size:
        return SummaryResult(None, None, False, "no footer (file too short)")
    try:
        f.seek(size - FOOTER_RECORD_SIZE - len(MAGIC))
        tail = f.read(FOOTER_RECORD_SIZE + len(MAGIC))
    except OSError as e:
        return SummaryResult(None, None, False, f"cannot read the footer ({e})")
    if tail[-len(MAGIC) :] != MAGIC:
        return SummaryResult(None, None, False, "no footer (the file does not end with the MCAP magic)")
    opcode, length = struct.unpack_from("<BQ", tail, 0)
    if opcode != Opcode.FOOTER or length != FOOTER_RECORD_SIZE - RECORD_HEADER_SIZE:
        return SummaryResult(None, None, False, "no footer before the closing magic")
    summary_start, summary_offset_start, summary_crc = struct.unpack_from("<QQI", tail, RECORD_HEADER_SIZE)
    footer = Footer(summary_start=summary_start, summary_offset_start=summary_offset_start, summary_crc=summary_crc)
    footer_pos = size - FOOTER_RECORD_SIZE - len(MAGIC)
    if summary_start == 0:
        return SummaryResult(None, footer, True, "the file has no summary section")
    if not len(MAGIC) <= summary_start <= footer_pos:
        return SummaryResult(None, footer, True, "the footer points to a summary "
                                                 f"at an impossible offset {summary_start}")
    f.seek(summary_start)
    data = f.read(footer_pos - summary_start)
    if summary_crc != 0:
        crc = zlib.crc32(data)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, summary_offset_start), crc)
        if crc != summary_crc:
            return SummaryResult(None, footer, True, "the summary section fails its CRC")
    summary = Summary()
    pos = 0
    try:
        while pos < len(data):
            if len(data) - pos < RECORD_HEADER_SIZE:
                raise CorruptRecordError("summary ends inside a record header")
            opcode, length = struct.unpack_from("<BQ", data, pos)
            body = data[pos + RECORD_HEADER_SIZE : pos + RECORD_HEADER_SIZE + length]
            if len(body) != length:
                raise CorruptRecordError("summary record runs past the footer")
            rec = parse_record(opcode, body)
            if isinstance(rec, Statistics):
                summary.statistics = rec
            elif isinstance(rec, Schema):
                summary.schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                summary.channels[rec.id] = rec
            elif isinstance(rec, ChunkIndex):
                summary.chunk_indexes.append(rec)
            elif isinstance(rec, AttachmentIndex):
                summary.attachment_indexes.append(rec)
            elif isinstance(rec, MetadataIndex):
                summary.metadata_indexes.append(rec)
            pos += RECORD_HEADER_SIZE + length
    except CorruptRecordError as e:
        return SummaryResult(None, footer, True, f"the summary section is corrupt ({e})")
    return SummaryResult(summary, footer, True, "")


def read_record_at(f: BinaryIO, offset: int, size: int, expected: int):
    """Read and parse the record of opcode ``expected`` at ``offset``; CorruptRecordError if not."""
    if offset < len(MAGIC) or offset + RECORD_HEADER_SIZE > size:
        raise CorruptRecordError(f"record offset {offset} outside the file")
    f.seek(offset)
    opcode, length = struct.unpack("<BQ", f.read(RECORD_HEADER_SIZE))
    if opcode != expected:
        raise CorruptRecordError(f"expected a {opcode_name(expected)} record at offset {offset}, "
                                 f"found {opcode_name(opcode)}")
    if offset + RECORD_HEADER_SIZE + length > size:
        raise CorruptRecordError(f"record at offset {offset} runs past the end of the file")
    return parse_record(opcode, f.read(length))


def read_message_index(f: BinaryIO, offset: int, size: int) -> MessageIndex:
    return read_record_at(f, offset, size, Opcode.MESSAGE_INDEX)
