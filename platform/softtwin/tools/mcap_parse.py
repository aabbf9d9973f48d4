"""Strict parsers for record bodies, built on the ``mcap`` record classes.

The ``mcap`` readers raise whatever a corrupt body makes them raise (struct errors,
unicode errors, EndOfFile, ...); these parsers turn every such failure into a
:class:`~softtwin.tools.mcap_format.CorruptRecord` so that callers can skip the record.
"""

from __future__ import annotations

import io
import struct
import zlib

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from .mcap_format import CorruptRecord, RecordingError, opcode_name


class _StrictBytes(io.BytesIO):
    """A BytesIO whose short reads raise, so a record claiming more bytes than it holds fails."""

    def read(self, n: int | None = -1) -> bytes:  # type: ignore[override]
        if n is None or n < 0:
            raise CorruptRecord("negative field length")
        data = super().read(n)
        if len(data) != n:
            raise CorruptRecord(f"field of {n} bytes runs past the end of the record")
        return data


def _stream(body: bytes) -> ReadDataStream:
    return ReadDataStream(_StrictBytes(body))


def _read_attachment(body: bytes) -> Attachment:
    s = _stream(body)
    log_time = s.read8()
    create_time = s.read8()
    name = s.read_prefixed_string()
    media_type = s.read_prefixed_string()
    data = s.read(s.read8())
    crc_end = s.count
    crc = s.read4()
    if crc != 0 and crc != zlib.crc32(body[:crc_end]):
        raise CorruptRecord(f"attachment {name!r}: CRC mismatch")
    return Attachment(create_time=create_time, log_time=log_time, name=name, media_type=media_type, data=data)


_READERS = {
    Opcode.HEADER: Header.read,
    Opcode.FOOTER: Footer.read,
    Opcode.SCHEMA: Schema.read,
    Opcode.CHANNEL: Channel.read,
    Opcode.MESSAGE_INDEX: MessageIndex.read,
    Opcode.CHUNK_INDEX: ChunkIndex.read,
    Opcode.ATTACHMENT_INDEX: AttachmentIndex.read,
    Opcode.STATISTICS: Statistics.read,
    Opcode.METADATA: Metadata.read,
    Opcode.METADATA_INDEX: MetadataIndex.read,
    Opcode.SUMMARY_OFFSET: SummaryOffset.read,
    Opcode.DATA_END: DataEnd.read,
}


def parse_record(opcode: int, body: bytes):
    """Parse the body of one record; ``None`` for an unknown (private or future) opcode.

    Raises :class:`CorruptRecord` if the bytes do not form a valid record of that type.
    """
    try:
        if opcode == Opcode.CHUNK:
            return parse_chunk(body)
        if opcode == Opcode.MESSAGE:
            if len(body) < 22:
                raise CorruptRecord(f"message record of {len(body)} bytes, shorter than its fixed fields")
            return Message.read(_stream(body), len(body))
        if opcode == Opcode.ATTACHMENT:
            return _read_attachment(body)
        reader = _READERS.get(opcode)
        if reader is None:
            return None
        return reader(_stream(body))
    except CorruptRecord:
        raise
    except Exception as e:  # struct, unicode, EndOfFile, ...: any failure of a corrupt record
        raise CorruptRecord(f"{opcode_name(opcode)} record does not parse ({type(e).__name__}: {e})") from None


def parse_chunk(body: bytes) -> Chunk:
    """Parse a Chunk record body strictly (the compressed data is not touched)."""
    try:
        start, end, usize, crc, clen = struct.unpack_from("<QQQII", body, 0)
        pos = 32
        compression = body[pos : pos + clen].decode("utf-8")
        if len(compression.encode()) != clen:
            raise CorruptRecord("chunk compression name runs past the record")
        pos += clen
        (rlen,) = struct.unpack_from("<Q", body, pos)
        pos += 8
        if pos + rlen > len(body):
            raise CorruptRecord(f"chunk data of {rlen} bytes runs past the end of the record")
        data = body[pos : pos + rlen]
    except CorruptRecord:
        raise
    except Exception as e:
        raise CorruptRecord(f"Chunk record does not parse ({type(e).__name__}: {e})") from None
    return Chunk(
        message_start_time=start,
        message_end_time=end,
        uncompressed_size=usize,
        uncompressed_crc=crc,
        compression=compression,
        data=data,
    )


def parse_header(first, where) -> Header:
    """The Header record a file must start with, or a RecordingError saying what is there instead."""
    if first.opcode != Opcode.HEADER:
        raise RecordingError(
            f"{where}: not a valid MCAP file: the first record is a {opcode_name(first.opcode)}, not a Header"
        )
    try:
        return parse_record(first.opcode, first.body)
    except CorruptRecord as e:
        raise RecordingError(f"{where}: corrupt MCAP header record ({e})") from None
