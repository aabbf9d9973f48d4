"""MCAP records, strictly: framing constants, the exceptions of the MCAP layer, parsers and chunks.

Built on the ``mcap`` package's record classes; every parse failure is a :class:`CorruptRecordError`
with the offset and opcode a person needs, instead of an exception from deep inside ``mcap``.
Chunks are decompressed (lz4, zstd, none) and their records listed with their offsets, for the
tolerant scanner, ``softtwin info`` and ``softtwin recover``.
"""

from __future__ import annotations

import io
import struct
import zlib
from dataclasses import dataclass
from typing import NamedTuple

from mcap import records as mcap_records
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Chunk, Header, Message, Schema

from softtwin.errors import SofttwinError

MAGIC = b"\x89MCAP0\r\n"
RECORD_HEADER_SIZE = 9  # opcode (1) + length (8)
RECORD_HEAD = struct.Struct("<BQ")
FOOTER_RECORD_SIZE = RECORD_HEADER_SIZE + 8 + 8 + 4
#: Topics of the companion channels that carry per-message attachments.
ATTACHMENT_TOPIC_PREFIX = "softtwin.attachment/"


class RecordingError(SofttwinError):
    """A recording the tools cannot use; the message says what is wrong, for a person."""


class OutputExistsError(RecordingError, FileExistsError):
    """The output file of a tool already exists (the tools never overwrite)."""


class CorruptRecordError(SofttwinError, ValueError):
    """A record (or chunk) whose bytes do not parse; the message says why."""


def opcode_name(opcode: int) -> str:
    try:
        return Opcode(opcode).name.title().replace("_", "")
    except ValueError:
        return f"opcode 0x{opcode:02x}"


class _StrictBytes(io.BytesIO):
    """A BytesIO whose short reads raise, so a record claiming more bytes than it holds fails."""

    def read(self, n: int | None = -1) -> bytes:  # type: ignore[override]
        if n is None or n < 0:
            raise CorruptRecordError("negative field length")
        data = super().read(n)
        if len(data) != n:
            raise CorruptRecordError(f"field of {n} bytes runs past the end of the record")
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
        raise CorruptRecordError(f"attachment {name!r}: CRC mismatch")
    return Attachment(create_time=create_time, log_time=log_time, name=name, media_type=media_type, data=data)


_READERS = {
    Opcode.HEADER: Header.read,
    Opcode.FOOTER: mcap_records.Footer.read,
    Opcode.SCHEMA: mcap_records.Schema.read,
    Opcode.CHANNEL: mcap_records.Channel.read,
    Opcode.MESSAGE_INDEX: mcap_records.MessageIndex.read,
    Opcode.CHUNK_INDEX: mcap_records.ChunkIndex.read,
    Opcode.ATTACHMENT_INDEX: mcap_records.AttachmentIndex.read,
    Opcode.STATISTICS: mcap_records.Statistics.read,
    Opcode.METADATA: mcap_records.Metadata.read,
    Opcode.METADATA_INDEX: mcap_records.MetadataIndex.read,
    Opcode.SUMMARY_OFFSET: mcap_records.SummaryOffset.read,
    Opcode.DATA_END: mcap_records.DataEnd.read,
}


def parse_record(opcode: int, body: bytes):
    """Parse the body of one record; ``None`` for an unknown (private or future) opcode.

    Raises :class:`CorruptRecordError` if the bytes do not form a valid record of that type.
    """
    try:
        if opcode == Opcode.CHUNK:
            return parse_chunk(body)
        if opcode == Opcode.MESSAGE:
            if len(body) < 22:
                raise CorruptRecordError(f"message record of {len(body)} bytes, shorter than its fixed fields")
            return Message.read(_stream(body), len(body))
        if opcode == Opcode.ATTACHMENT:
            return _read_attachment(body)
        reader = _READERS.get(opcode)
        if reader is None:
            return None
        return reader(_stream(body))
    except CorruptRecordError:
        raise
    except Exception as e:  # struct, unicode, EndOfFile, ...: any failure of a corrupt record
        raise CorruptRecordError(f"{opcode_name(opcode)} record does not parse ({type(e).__name__}: {e})") from None


def parse_chunk(body: bytes) -> Chunk:
    """Parse a Chunk record body strictly (the compressed data is not touched)."""
    try:
        start, end, usize, crc, clen = struct.unpack_from("<QQQII", body, 0)
        pos = 32
        compression = body[pos : pos + clen].decode("utf-8")
        if len(compression.encode()) != clen:
            raise CorruptRecordError("chunk compression name runs past the record")
        pos += clen
        (rlen,) = struct.unpack_from("<Q", body, pos)
        pos += 8
        if pos + rlen > len(body):
            raise CorruptRecordError(f"chunk data of {rlen} bytes runs past the end of the record")
        data = body[pos : pos + rlen]
    except CorruptRecordError:
        raise
    except Exception as e:
        raise CorruptRecordError(f"Chunk record does not parse ({type(e).__name__}: {e})") from None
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
    except CorruptRecordError as e:
        raise RecordingError(f"{where}: corrupt MCAP header record ({e})") from None


_STRICT_ALLOC_LIMIT = 256 << 20


def _zstd_decompress(chunk: Chunk) -> tuple[bytes, bool]:
    try:
        # lazy: only the codec a chunk uses is imported
        import zstandard
    except ImportError:
        raise CorruptRecordError("zstd chunk but the zstandard package is not installed") from None
    usize = chunk.uncompressed_size
    try:
        declared = zstandard.frame_content_size(chunk.data)
    except zstandard.ZstdError:
        declared = -2
    if declared == usize or (declared == -1 and usize <= _STRICT_ALLOC_LIMIT):
        # What the ordinary readers do (bounded by the declared size): normally one pass.
        try:
            data = zstandard.decompress(chunk.data, max_output_size=max(usize, 1))
            if len(data) == usize:
                return data, True
        except zstandard.ZstdError:
            pass
    # Streaming, bounded by the chunk's declared size, so a corrupt frame header cannot make
    # us allocate gigabytes. If this works where the readers' way failed, the content may
    # still be intact (the CRC decides) but the chunk must be re-encoded.
    limit = usize + 1
    reader = zstandard.ZstdDecompressor().stream_reader(io.BytesIO(chunk.data), read_across_frames=True)
    parts, total = [], 0
    while total < limit:
        part = reader.read(min(limit - total, 1 << 20))
        if not part:
            break
        parts.append(part)
        total += len(part)
    return b"".join(parts), False


def _decompress(chunk: Chunk) -> tuple[bytes, bool]:
    """(uncompressed bytes, whether ordinary readers decode the compressed data as is)."""
    if chunk.compression == "":
        return chunk.data, True
    if chunk.compression == "zstd":
        return _zstd_decompress(chunk)
    if chunk.compression == "lz4":
        try:
            # lazy: only the codec a chunk uses is imported
            import lz4.frame
        except ImportError:
            raise CorruptRecordError("lz4 chunk but the lz4 package is not installed") from None
        return lz4.frame.decompress(chunk.data), True
    raise CorruptRecordError(f"unsupported chunk compression {chunk.compression!r}")


def compress(data: bytes, compression: str) -> bytes:
    """Compress chunk data the way the mcap writer does."""
    if compression == "":
        return data
    if compression == "zstd":
        # lazy: only the codec a chunk uses is imported
        import zstandard

        return zstandard.ZstdCompressor().compress(data)
    if compression == "lz4":
        # lazy: only the codec a chunk uses is imported
        import lz4.frame

        return lz4.frame.compress(data)
    raise ValueError(f"unsupported chunk compression {compression!r}")


class MessageHead(NamedTuple):
    """The fixed fields of a Message record inside a chunk (the payload is not copied)."""

    channel_id: int
    sequence: int
    log_time: int
    publish_time: int


_MESSAGE_HEAD = struct.Struct("<HIQQ")


@dataclass
class DecodedChunk:
    #: ``(offset in the uncompressed data, record)`` for every Schema, Channel and Message
    records: list[tuple[int, Schema | Channel | MessageHead]]
    #: the uncompressed data
    data: bytes
    #: ordinary readers decompress the chunk as it is (else it must be re-encoded)
    canonical: bool


def decode_chunk(chunk: Chunk) -> DecodedChunk:
    """Decompress a chunk, check its size and CRC, and parse its records.

    Messages come as :class:`MessageHead`; other record types inside a chunk are skipped,
    as the spec says. Raises :class:`CorruptRecordError` on any failure (decompression, size,
    CRC, record framing).
    """
    try:
        data, canonical = _decompress(chunk)
    except CorruptRecordError:
        raise
    except Exception as e:  # zstd.ZstdError, lz4 RuntimeError, MemoryError on a corrupt size
        raise CorruptRecordError(f"{chunk.compression} chunk does not decompress ({type(e).__name__}: {e})") from None
    if len(data) != chunk.uncompressed_size:
        raise CorruptRecordError(f"chunk decompresses to {len(data)} bytes, its header says {chunk.uncompressed_size}")
    if chunk.uncompressed_crc != 0:
        crc = zlib.crc32(data)
        if crc != chunk.uncompressed_crc:
            raise CorruptRecordError(f"chunk CRC mismatch (expected {chunk.uncompressed_crc:08x}, got {crc:08x})")
    out: list[tuple[int, Schema | Channel | MessageHead]] = []
    append = out.append
    pos, n = 0, len(data)
    unpack_head = RECORD_HEAD.unpack_from
    unpack_msg = _MESSAGE_HEAD.unpack_from
    while pos < n:
        if n - pos < RECORD_HEADER_SIZE:
            raise CorruptRecordError(f"chunk ends inside a record header at offset {pos}")
        opcode, length = unpack_head(data, pos)
        body_start = pos + RECORD_HEADER_SIZE
        if length > n - body_start:
            raise CorruptRecordError(f"record at offset {pos} of the chunk runs past its end")
        if opcode == Opcode.MESSAGE:
            if length < _MESSAGE_HEAD.size:
                raise CorruptRecordError(f"message record at offset {pos} of the chunk is too short")
            append((pos, MessageHead._make(unpack_msg(data, body_start))))
        elif opcode == Opcode.SCHEMA or opcode == Opcode.CHANNEL:
            append((pos, parse_record(opcode, data[body_start : body_start + length])))
        pos = body_start + length
    return DecodedChunk(out, data, canonical)
