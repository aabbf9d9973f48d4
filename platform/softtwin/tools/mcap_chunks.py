"""Chunk data: decompression (bounded, CRC-checked), record decoding and re-compression.

Separate from the record parsers because this is the costly, compression-specific part:
zstd/lz4 handling, the guard against corrupt size fields, and the light-weight
:class:`MessageHead` decoding that lets info and recover walk a chunk without copying
message payloads.
"""

from __future__ import annotations

import io
import struct
import zlib
from dataclasses import dataclass
from typing import NamedTuple

from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Schema

from .mcap_format import RECORD_HEAD, RECORD_HEADER_SIZE, CorruptRecord
from .mcap_parse import parse_record

_STRICT_ALLOC_LIMIT = 256 << 20


def _zstd_decompress(chunk: Chunk) -> tuple[bytes, bool]:
    try:
        import zstandard
    except ImportError:
        raise CorruptRecord("zstd chunk but the zstandard package is not installed") from None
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
            import lz4.frame
        except ImportError:
            raise CorruptRecord("lz4 chunk but the lz4 package is not installed") from None
        return lz4.frame.decompress(chunk.data), True
    raise CorruptRecord(f"unsupported chunk compression {chunk.compression!r}")


def compress(data: bytes, compression: str) -> bytes:
    """Compress chunk data the way the mcap writer does."""
    if compression == "":
        return data
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdCompressor().compress(data)
    if compression == "lz4":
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
    as the spec says. Raises :class:`CorruptRecord` on any failure (decompression, size,
    CRC, record framing).
    """
    try:
        data, canonical = _decompress(chunk)
    except CorruptRecord:
        raise
    except Exception as e:  # zstd.ZstdError, lz4 RuntimeError, MemoryError on a corrupt size
        raise CorruptRecord(f"{chunk.compression} chunk does not decompress ({type(e).__name__}: {e})") from None
    if len(data) != chunk.uncompressed_size:
        raise CorruptRecord(f"chunk decompresses to {len(data)} bytes, its header says {chunk.uncompressed_size}")
    if chunk.uncompressed_crc != 0:
        crc = zlib.crc32(data)
        if crc != chunk.uncompressed_crc:
            raise CorruptRecord(f"chunk CRC mismatch (expected {chunk.uncompressed_crc:08x}, got {crc:08x})")
    out: list[tuple[int, Schema | Channel | MessageHead]] = []
    append = out.append
    pos, n = 0, len(data)
    unpack_head = RECORD_HEAD.unpack_from
    unpack_msg = _MESSAGE_HEAD.unpack_from
    while pos < n:
        if n - pos < RECORD_HEADER_SIZE:
            raise CorruptRecord(f"chunk ends inside a record header at offset {pos}")
        opcode, length = unpack_head(data, pos)
        body_start = pos + RECORD_HEADER_SIZE
        if length > n - body_start:
            raise CorruptRecord(f"record at offset {pos} of the chunk runs past its end")
        if opcode == Opcode.MESSAGE:
            if length < _MESSAGE_HEAD.size:
                raise CorruptRecord(f"message record at offset {pos} of the chunk is too short")
            append((pos, MessageHead._make(unpack_msg(data, body_start))))
        elif opcode == Opcode.SCHEMA or opcode == Opcode.CHANNEL:
            append((pos, parse_record(opcode, data[body_start : body_start + length])))
        pos = body_start + length
    return DecodedChunk(out, data, canonical)
