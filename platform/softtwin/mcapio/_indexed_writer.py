"""The output side of recovery: an MCAP writer that keeps every index.

Copies chunks byte for byte (re-encoding only what readers would reject), gathers loose messages into
chunks and writes the full summary and footer; what to keep is decided in :mod:`.recover`.
"""

from __future__ import annotations

import struct
import zlib
from collections import defaultdict
from typing import BinaryIO

from mcap.data_stream import RecordBuilder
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

from .records import MAGIC, DecodedChunk, MessageHead, compress
from .scan import RawRecord

#: size of the chunks built for messages found outside chunks
LOOSE_CHUNK_SIZE = 256 * 1024


def _record_bytes(rec) -> bytes:
    rb = RecordBuilder()
    rec.write(rb)
    return rb.end()


class _LooseChunk:
    """Messages found outside any chunk, gathered into one uncompressed chunk with its index."""

    def __init__(self) -> None:
        self._records = RecordBuilder()
        self.index: dict[int, list[tuple[int, int]]] = {}
        self.start_time: int | None = None
        self.end_time: int | None = None

    @property
    def size(self) -> int:
        return self._records.count

    def add(self, msg: Message) -> None:
        self.index.setdefault(msg.channel_id, []).append((msg.log_time, self._records.count))
        msg.write(self._records)
        t = msg.log_time
        self.start_time = t if self.start_time is None else min(self.start_time, t)
        self.end_time = t if self.end_time is None else max(self.end_time, t)

    def chunk(self) -> Chunk:
        data = self._records.end()
        return Chunk(compression="", data=data, message_start_time=self.start_time or 0,
                     message_end_time=self.end_time or 0, uncompressed_crc=zlib.crc32(data),
                     uncompressed_size=len(data))


class IndexedWriter:
    """Writes an MCAP file from records and raw chunks, keeping every index for the summary."""

    def __init__(self, out: BinaryIO):
        self._out = out
        self.pos = 0
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.chunk_indexes: list[ChunkIndex] = []
        self.attachment_indexes: list[AttachmentIndex] = []
        self.metadata_indexes: list[MetadataIndex] = []
        self.channel_counts: dict[int, int] = defaultdict(int)
        self.message_count = 0
        self.start_time: int | None = None
        self.end_time: int | None = None
        self._loose = _LooseChunk()
        #: chunks whose content was intact but whose compressed form had to be re-encoded
        self.reencoded = 0

    def _write(self, data: bytes) -> int:
        offset = self.pos
        self._out.write(data)
        self.pos += len(data)
        return offset

    def start(self, header: Header) -> None:
        self._write(MAGIC)
        self._write(_record_bytes(header))

    # definitions -----------------------------------------------------------
    def add_schema(self, schema: Schema, write: bool) -> None:
        """Note a schema (``write``: also write it as a top-level record)."""
        if write:
            self._write(_record_bytes(schema))
        if schema.id != 0:
            self.schemas[schema.id] = schema

    def add_channel(self, channel: Channel, write: bool) -> None:
        if write:
            self._write(_record_bytes(channel))
        self.channels[channel.id] = channel

    # messages ---------------------------------------------------------------
    def _note_message(self, msg: Message | MessageHead) -> None:
        self.message_count += 1
        self.channel_counts[msg.channel_id] += 1
        t = msg.log_time
        if self.start_time is None or t < self.start_time:
            self.start_time = t
        if self.end_time is None or t > self.end_time:
            self.end_time = t

    def add_chunk(self, raw: RawRecord, chunk: Chunk, decoded: DecodedChunk) -> None:
        """Copy a valid chunk byte for byte (re-encoded only if readers could not
        decompress it as is), then write its message indexes."""
        self.flush_loose()
        records = decoded.records
        rewrite = False
        if not decoded.canonical:
            chunk = Chunk(
                compression=chunk.compression,
                data=compress(decoded.data, chunk.compression),
                message_start_time=chunk.message_start_time,
                message_end_time=chunk.message_end_time,
                uncompressed_crc=zlib.crc32(decoded.data),
                uncompressed_size=len(decoded.data),
            )
            rewrite = True
            self.reencoded += 1
        index: dict[int, list[tuple[int, int]]] = {}
        t0 = t1 = None
        for off, rec in records:
            if isinstance(rec, MessageHead):
                index.setdefault(rec.channel_id, []).append((rec.log_time, off))
                self._note_message(rec)
                t0 = rec.log_time if t0 is None else min(t0, rec.log_time)
                t1 = rec.log_time if t1 is None else max(t1, rec.log_time)
        if t0 is not None and (t0, t1) != (chunk.message_start_time, chunk.message_end_time):
            # the chunk header (not covered by any CRC) disagrees with its messages: fix it
            rewrite = True
            chunk = Chunk(
                compression=chunk.compression,
                data=chunk.data,
                message_start_time=t0,
                message_end_time=t1,
                uncompressed_crc=chunk.uncompressed_crc,
                uncompressed_size=chunk.uncompressed_size,
            )
        data = _record_bytes(chunk) if rewrite else raw.raw()
        self._write_chunk(data, chunk, index)

    def _write_chunk(self, data: bytes, chunk: Chunk, index: dict[int, list[tuple[int, int]]]) -> None:
        start = self._write(data)
        mi_start = self.pos
        offsets: dict[int, int] = {}
        for channel_id, entries in index.items():
            offsets[channel_id] = self._write(_record_bytes(MessageIndex(channel_id=channel_id, records=entries)))
        self.chunk_indexes.append(
            ChunkIndex(
                message_start_time=chunk.message_start_time,
                message_end_time=chunk.message_end_time,
                chunk_start_offset=start,
                chunk_length=len(data),
                message_index_offsets=offsets,
                message_index_length=self.pos - mi_start,
                compression=chunk.compression,
                compressed_size=len(chunk.data),
                uncompressed_size=chunk.uncompressed_size,
            )
        )

    def add_loose_message(self, msg: Message) -> None:
        """A message found outside any chunk: gathered into an uncompressed chunk."""
        self._loose.add(msg)
        self._note_message(msg)
        if self._loose.size >= LOOSE_CHUNK_SIZE:
            self.flush_loose()

    def flush_loose(self) -> None:
        loose = self._loose
        if not loose.index:
            return
        self._loose = _LooseChunk()
        chunk = loose.chunk()
        self._write_chunk(_record_bytes(chunk), chunk, loose.index)

    # other records ----------------------------------------------------------
    def add_metadata(self, md: Metadata) -> None:
        self.flush_loose()
        data = _record_bytes(md)
        offset = self._write(data)
        self.metadata_indexes.append(MetadataIndex(offset=offset, length=len(data), name=md.name))

    def add_attachment(self, att: Attachment) -> None:
        self.flush_loose()
        data = _record_bytes(att)
        offset = self._write(data)
        self.attachment_indexes.append(
            AttachmentIndex(
                offset=offset,
                length=len(data),
                log_time=att.log_time,
                create_time=att.create_time,
                data_size=len(att.data),
                name=att.name,
                media_type=att.media_type,
            )
        )

    def add_raw(self, raw: RawRecord) -> None:
        """A private (0x80-0xff) record, copied as is."""
        self.flush_loose()
        self._write(raw.raw())

    # summary ----------------------------------------------------------------
    def finish(self) -> None:
        self.flush_loose()
        self._write(_record_bytes(DataEnd(data_section_crc=0)))
        summary_start = self.pos
        rb = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(opcode: Opcode, records) -> None:
            records = list(records)
            if not records:
                return
            begin = rb.count
            for r in records:
                r.write(rb)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + begin,
                                         group_length=rb.count - begin))

        group(Opcode.SCHEMA, (self.schemas[k] for k in sorted(self.schemas)))
        group(Opcode.CHANNEL, (self.channels[k] for k in sorted(self.channels)))
        stats = Statistics(
            message_count=self.message_count,
            schema_count=len(self.schemas),
            channel_count=len(self.channels),
            attachment_count=len(self.attachment_indexes),
            metadata_count=len(self.metadata_indexes),
            chunk_count=len(self.chunk_indexes),
            message_start_time=self.start_time or 0,
            message_end_time=self.end_time or 0,
            channel_message_counts=dict(self.channel_counts),
        )
        group(Opcode.STATISTICS, [stats])
        group(Opcode.CHUNK_INDEX, self.chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, self.attachment_indexes)
        group(Opcode.METADATA_INDEX, self.metadata_indexes)
        summary_offset_start = summary_start + rb.count
        for o in offsets:
            o.write(rb)
        summary = rb.end()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, summary_offset_start), crc)
        self._write(summary)
        self._write(_record_bytes(Footer(summary_start=summary_start, summary_offset_start=summary_offset_start,
                                         summary_crc=crc)))
        self._write(MAGIC)
