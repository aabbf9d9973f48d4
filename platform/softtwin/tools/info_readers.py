"""How ``softtwin info`` reads one MCAP file: from its summary, or by a full scan.

A finalized file is described from its summary section (statistics and indexes, plus
the message indexes that give exact first and last times); a file without a usable
summary is scanned record by record, which sees exactly what ``softtwin recover`` would
keep. :func:`inspect_file` picks the way; merging files into one timeline is in
:mod:`softtwin.tools.info`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Message, Metadata, Schema

from .info_model import AttachmentInfo, FileInfo
from .mcap_files import (
    MAGIC,
    CorruptRecord,
    MessageHead,
    RecordScanner,
    decode_chunk,
    open_mcap,
    opcode_name,
    parse_chunk,
    parse_header,
    parse_record,
    read_message_index,
    read_record_at,
    read_summary,
)


@dataclass
class _Chan:
    channel: Channel
    schema: Schema | None
    count: int = 0
    first: int | None = None
    last: int | None = None


@dataclass
class _FileData:
    info: FileInfo
    channels: list[_Chan]
    metadata: list[Metadata]
    attachments: list[AttachmentInfo]


class _NeedScan(Exception):
    """The summary is not enough: scan the file."""


def _from_summary(f, size: int, summary, info: FileInfo) -> _FileData:
    stats = summary.statistics
    if stats is None:
        raise _NeedScan("the summary has no statistics")
    if stats.message_count and not summary.chunk_indexes:
        raise _NeedScan("the summary has no chunk index")
    chans: list[_Chan] = []
    for cid in sorted(summary.channels):
        ch = summary.channels[cid]
        schema = summary.schemas.get(ch.schema_id) if ch.schema_id else None
        c = _Chan(ch, schema, count=stats.channel_message_counts.get(cid, 0))
        if c.count:
            with_ch = [ci for ci in summary.chunk_indexes if cid in ci.message_index_offsets]
            if not with_ch:
                raise _NeedScan(f"no message index for channel {ch.topic}")
            try:
                for ci in sorted(with_ch, key=lambda ci: ci.message_start_time):
                    if c.first is not None and ci.message_start_time >= c.first:
                        break
                    mi = read_message_index(f, ci.message_index_offsets[cid], size)
                    if mi.records:
                        t = min(t for t, _ in mi.records)
                        c.first = t if c.first is None else min(c.first, t)
                for ci in sorted(with_ch, key=lambda ci: ci.message_end_time, reverse=True):
                    if c.last is not None and ci.message_end_time <= c.last:
                        break
                    mi = read_message_index(f, ci.message_index_offsets[cid], size)
                    if mi.records:
                        t = max(t for t, _ in mi.records)
                        c.last = t if c.last is None else max(c.last, t)
            except CorruptRecord as e:
                raise _NeedScan(f"a message index is unreadable ({e})") from None
        chans.append(c)
    if stats.metadata_count > len(summary.metadata_indexes) or stats.attachment_count > len(summary.attachment_indexes):
        raise _NeedScan("the summary does not index every metadata record or attachment")
    metadata: list[Metadata] = []
    try:
        for mi in summary.metadata_indexes:
            metadata.append(read_record_at(f, mi.offset, size, Opcode.METADATA))
    except CorruptRecord as e:
        raise _NeedScan(f"a metadata record is unreadable ({e})") from None
    attachments = [
        AttachmentInfo(a.name, a.media_type, a.data_size, a.log_time, a.create_time, info.path.name)
        for a in summary.attachment_indexes
    ]
    info.indexed = True
    info.messages = stats.message_count
    info.chunks = len(summary.chunk_indexes)
    info.compression = sorted({ci.compression or "none" for ci in summary.chunk_indexes})
    if stats.message_count:
        info.start_ns, info.end_ns = stats.message_start_time, stats.message_end_time
    return _FileData(info, chans, metadata, attachments)


def _scan(f, size: int, info: FileInfo) -> _FileData:
    scanner = RecordScanner(f, size)
    schemas: dict[int, Schema] = {}
    chans: dict[int, _Chan] = {}
    metadata: list[Metadata] = []
    attachments: list[AttachmentInfo] = []
    compression: set[str] = set()
    unknown_channels = 0

    def define(rec) -> None:
        if isinstance(rec, Schema):
            schemas.setdefault(rec.id, rec)
        elif isinstance(rec, Channel) and rec.id not in chans:
            chans[rec.id] = _Chan(rec, schemas.get(rec.schema_id) if rec.schema_id else None)

    def count(msg: Message | MessageHead) -> None:
        nonlocal unknown_channels
        c = chans.get(msg.channel_id)
        if c is None:
            unknown_channels += 1
            c = chans[msg.channel_id] = _Chan(
                Channel(id=msg.channel_id, topic=f"(unknown channel {msg.channel_id})", message_encoding="",
                        schema_id=0, metadata={}),
                None,
            )
        c.count += 1
        t = msg.log_time
        c.first = t if c.first is None else min(c.first, t)
        c.last = t if c.last is None else max(c.last, t)
        info.start_ns = t if info.start_ns is None else min(info.start_ns, t)
        info.end_ns = t if info.end_ns is None else max(info.end_ns, t)
        info.messages += 1

    for raw in scanner:
        op = raw.opcode
        if op == Opcode.DATA_END:
            break
        try:
            if op == Opcode.CHUNK:
                chunk = parse_chunk(raw.body)
                records = decode_chunk(chunk).records
                info.chunks += 1
                compression.add(chunk.compression or "none")
                for _, rec in records:
                    if isinstance(rec, MessageHead):
                        count(rec)
                    else:
                        define(rec)
                continue
            rec = parse_record(op, raw.body)
        except CorruptRecord as e:
            if op == Opcode.CHUNK:
                info.chunks_bad += 1
            info.notes.append(f"corrupt {opcode_name(op)} record at offset {raw.offset} skipped: {e}")
            continue
        if isinstance(rec, Message):
            count(rec)
        elif isinstance(rec, (Schema, Channel)):
            define(rec)
        elif isinstance(rec, Metadata):
            metadata.append(rec)
        elif isinstance(rec, Attachment):
            attachments.append(
                AttachmentInfo(rec.name, rec.media_type, len(rec.data), rec.log_time, rec.create_time, info.path.name)
            )
    else:
        if not scanner.complete:
            info.unreadable_bytes = size - scanner.stop_offset
            info.stop_reason = scanner.stop_reason
    # Channels defined after their messages (not in a valid file) still get their schema.
    for c in chans.values():
        if c.schema is None and c.channel.schema_id:
            c.schema = schemas.get(c.channel.schema_id)
    if unknown_channels:
        info.notes.append(f"{unknown_channels} messages on channels whose definition is missing")
    info.compression = sorted(compression)
    return _FileData(info, list(chans.values()), metadata, attachments)


def inspect_file(path: Path) -> _FileData:
    f, size = open_mcap(path)
    with f:
        found = read_summary(f, size)
        info = FileInfo(path=path, size=size, finalized=found.finalized, indexed=False)
        # the header: the first record
        f.seek(len(MAGIC))
        scanner = RecordScanner(f, size)
        first = next(iter(scanner), None)
        if first is None:
            if size == len(MAGIC):
                info.notes.append("no records: the file holds only the MCAP magic")
            else:
                info.notes.append(f"no complete record: {scanner.stop_reason}")
            info.unreadable_bytes = size - scanner.stop_offset
            info.stop_reason = scanner.stop_reason
            return _FileData(info, [], [], [])
        header = parse_header(first, path)
        info.profile, info.library = header.profile, header.library
        if path.name.endswith(".active") and found.finalized:
            info.notes.append("finalized but still named .active (the writer stopped before renaming it)")
        if found.summary is not None:
            try:
                return _from_summary(f, size, found.summary, info)
            except _NeedScan as e:
                info.notes.append(f"summary not usable ({e}): scanned the whole file")
        elif found.finalized:
            info.notes.append(f"{found.reason}: scanned the whole file")
        info = FileInfo(path=path, size=size, finalized=found.finalized, indexed=False, notes=info.notes,
                        profile=header.profile, library=header.library)
        return _scan(f, size, info)
