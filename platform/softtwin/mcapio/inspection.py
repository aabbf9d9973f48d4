"""What is in a recording (one file, several, or a split session), for ``softtwin info``.

:func:`inspect_recording` gathers the files (size, finalized or not), start, end, every channel
(topic, schema, encoding, count, rate, first and last time), the metadata records and attachments.
A finalized file is read from its summary (no full read); one without a usable summary (truncated,
``.active``) is scanned record by record, which sees exactly what ``softtwin recover`` would keep.

The recorder writes its session counters so far into ``softtwin.stats`` of every file of a session:
within one session the last file's record is the total (``*_in_file`` counters add up); records of
different sessions add up.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable

from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Message, Metadata, Schema

from .records import (
    ATTACHMENT_TOPIC_PREFIX,
    MAGIC,
    CorruptRecordError,
    MessageHead,
    RecordingError,
    decode_chunk,
    opcode_name,
    parse_chunk,
    parse_header,
    parse_record,
)
from .scan import RecordScanner, open_mcap
from .sessions import session_files
from .summary import read_message_index, read_record_at, read_summary

NOT_FINALIZED = "not finalized: run softtwin recover"
SESSION_METADATA = "softtwin.session"
STATS_METADATA = "softtwin.stats"


@dataclass
class FileInfo:
    path: Path
    size: int
    #: the file ends with a footer and the closing magic
    finalized: bool
    #: described from the summary section (no full read)
    indexed: bool
    messages: int = 0
    chunks: int = 0
    chunks_bad: int = 0
    start_ns: int | None = None
    end_ns: int | None = None
    profile: str = ""
    library: str = ""
    compression: list[str] = field(default_factory=list)
    #: bytes at the end that could not be read (scanned files only)
    unreadable_bytes: int = 0
    #: why the scan stopped (scanned files only)
    stop_reason: str = ""
    notes: list[str] = field(default_factory=list)


@dataclass
class ChannelInfo:
    topic: str
    schema_name: str
    schema_encoding: str
    message_encoding: str
    count: int
    first_ns: int | None
    last_ns: int | None
    metadata: dict[str, str] = field(default_factory=dict)

    @property
    def is_attachment_channel(self) -> bool:
        return self.topic.startswith(ATTACHMENT_TOPIC_PREFIX)

    @property
    def payload(self) -> str:
        return self.metadata.get("softtwin.payload", "")

    @property
    def rate_hz(self) -> float | None:
        """Mean rate: (count - 1) / (last - first); None for fewer than 2 messages."""
        if self.count < 2 or self.first_ns is None or self.last_ns is None or self.last_ns <= self.first_ns:
            return None
        return (self.count - 1) / ((self.last_ns - self.first_ns) / 1e9)


@dataclass
class MetadataInfo:
    name: str
    file: str
    data: dict[str, str]


@dataclass
class AttachmentInfo:
    name: str
    media_type: str
    size: int
    log_time_ns: int
    create_time_ns: int
    file: str


@dataclass
class DropInfo:
    """Drops reported in ``softtwin.stats``."""

    total: int = 0
    #: dropped_<reason> counters (queue_full, type_change, ...), without the prefix
    by_reason: dict[str, int] = field(default_factory=dict)
    #: per key drops (dropped.<key> + type_change.<key>) that are not zero
    by_key: dict[str, int] = field(default_factory=dict)
    decode_errors: int = 0


@dataclass
class RecordingInfo:
    files: list[FileInfo]
    #: data channels (companion ``softtwin.attachment/...`` channels are in attachment_channels)
    channels: list[ChannelInfo]
    attachment_channels: list[ChannelInfo]
    metadata: list[MetadataInfo]
    attachments: list[AttachmentInfo]
    start_ns: int | None
    end_ns: int | None
    #: fields of the first ``softtwin.session`` record ({} if none)
    session: dict[str, str]
    #: ``softtwin.stats`` merged over the files (numbers as int), {} if none
    stats: dict[str, int | str]
    drops: DropInfo | None
    notes: list[str]

    @property
    def finalized(self) -> bool:
        return all(f.finalized for f in self.files)

    @property
    def message_count(self) -> int:
        """Messages on data channels (not counting attachment side channels)."""
        return sum(c.count for c in self.channels)

    @property
    def duration_s(self) -> float:
        if self.start_ns is None or self.end_ns is None:
            return 0.0
        return (self.end_ns - self.start_ns) / 1e9

    @property
    def size(self) -> int:
        return sum(f.size for f in self.files)


def _to_int(v: str) -> int | str:
    try:
        return int(v)
    except (TypeError, ValueError):
        try:
            x = float(v)
            return int(x) if x.is_integer() else v
        except (TypeError, ValueError):
            return v


def merge_stats(records: list[MetadataInfo], session_of: dict[str, str]) -> dict[str, int | str]:
    """Merge the ``softtwin.stats`` records of the files, in timeline order.

    The recorder writes its session counters so far into every file of a session, so
    within one session (same ``session_id``) the last file's record wins, except the
    per-file counters (``*_in_file``) which are summed. Records of different sessions
    (or of files without a session record) are summed.
    """
    per_session: dict[str, dict[str, int | str]] = {}
    for md in records:
        data = {k: _to_int(v) for k, v in md.data.items()}
        sid = session_of.get(md.file) or f"file:{md.file}"
        old = per_session.get(sid)
        if old is not None:
            for k, v in old.items():
                if k.endswith("_in_file") and isinstance(v, int) and isinstance(data.get(k), int):
                    data[k] = v + data[k]
        per_session[sid] = data
    merged: dict[str, int | str] = {}
    for data in per_session.values():
        for k, v in data.items():
            old = merged.get(k)
            if isinstance(v, int) and isinstance(old, int):
                merged[k] = old + v
            else:
                merged[k] = v  # first value, or a non-numeric one: the last wins
    return merged


def collect_drops(stats: dict[str, int | str]) -> DropInfo:
    d = DropInfo()
    for k, v in stats.items():
        if not isinstance(v, int):
            continue
        if k == "dropped_total":
            d.total = v
        elif k.startswith("dropped_"):
            d.by_reason[k[len("dropped_"):]] = v
        elif k.startswith(("dropped.", "type_change.")) and v:
            key = k.split(".", 1)[1]
            d.by_key[key] = d.by_key.get(key, 0) + v
        elif k == "decode_errors":
            d.decode_errors = v
    if "dropped_total" not in stats:
        d.total = sum(d.by_reason.values()) or sum(d.by_key.values())
    return d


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
            except CorruptRecordError as e:
                raise _NeedScan(f"a message index is unreadable ({e})") from None
        chans.append(c)
    if stats.metadata_count > len(summary.metadata_indexes) or stats.attachment_count > len(summary.attachment_indexes):
        raise _NeedScan("the summary does not index every metadata record or attachment")
    metadata: list[Metadata] = []
    try:
        for mi in summary.metadata_indexes:
            metadata.append(read_record_at(f, mi.offset, size, Opcode.METADATA))
    except CorruptRecordError as e:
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
        except CorruptRecordError as e:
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


# Moved with the renderers, still importable from here.


def _as_paths(paths) -> list[Path]:
    if isinstance(paths, (str, Path)):
        return [Path(paths)]
    return [Path(p) for p in paths]


def inspect_recording(paths: str | Path | Iterable[str | Path]) -> RecordingInfo:
    """Describe one timeline made of one or more MCAP files.

    ``paths``: a file, a manifest ``NAME.session.json``, a session folder, or several of
    them (each resolved with :func:`~softtwin.mcapio.sessions.session_files`; files are
    taken in that order, each once). Raises :class:`RecordingError` for a missing path or a
    file that is not MCAP.
    """
    files: list[Path] = []
    seen: set[Path] = set()
    for p in _as_paths(paths):
        for fp in session_files(p):
            key = fp.resolve()
            if key not in seen:
                seen.add(key)
                files.append(fp)
    if not files:
        raise RecordingError("no recording given")
    datas = [inspect_file(fp) for fp in files]

    merged: dict[tuple[str, str, str, str], ChannelInfo] = {}
    for d in datas:
        for c in d.channels:
            schema_name = c.schema.name if c.schema else ""
            schema_enc = c.schema.encoding if c.schema else ""
            key = (c.channel.topic, schema_name, schema_enc, c.channel.message_encoding)
            ci = merged.get(key)
            if ci is None:
                merged[key] = ChannelInfo(c.channel.topic, schema_name, schema_enc, c.channel.message_encoding,
                                          c.count, c.first, c.last, dict(c.channel.metadata))
                continue
            ci.count += c.count
            if c.first is not None:
                ci.first_ns = c.first if ci.first_ns is None else min(ci.first_ns, c.first)
            if c.last is not None:
                ci.last_ns = c.last if ci.last_ns is None else max(ci.last_ns, c.last)
            for k, v in c.channel.metadata.items():
                ci.metadata.setdefault(k, v)
    all_channels = sorted(merged.values(), key=lambda c: (c.topic, c.schema_name))
    channels = [c for c in all_channels if not c.is_attachment_channel]
    side = [c for c in all_channels if c.is_attachment_channel]

    metadata = [MetadataInfo(m.name, d.info.path.name, dict(m.metadata)) for d in datas for m in d.metadata]
    attachments = [a for d in datas for a in d.attachments]
    starts = [d.info.start_ns for d in datas if d.info.start_ns is not None]
    ends = [d.info.end_ns for d in datas if d.info.end_ns is not None]

    session_records = [m for m in metadata if m.name == SESSION_METADATA]
    session = dict(session_records[0].data) if session_records else {}
    stats_records = [m for m in metadata if m.name == STATS_METADATA]
    session_of = {m.file: m.data.get("session_id", "") for m in session_records}
    stats = merge_stats(stats_records, session_of)
    drops = collect_drops(stats) if stats_records else None

    notes: list[str] = []
    unfinished = [d.info for d in datas if not d.info.finalized]
    if unfinished:
        names = ", ".join(i.path.name for i in unfinished)
        notes.append(f"{names}: {NOT_FINALIZED}")
    if stats_records:
        with_stats = {m.file for m in stats_records}
        missing = [d.info.path.name for d in datas if d.info.path.name not in with_stats]
        if missing:
            notes.append(f"no {STATS_METADATA} record in {', '.join(missing)} (counts written on finish are missing)")
    if len(session_records) > 1:
        ids = {m.data.get("session_id") for m in session_records}
        if len(ids) > 1:
            notes.append(f"the files come from {len(ids)} different sessions (session_id differs)")
    for d in datas:
        for n in d.info.notes:
            notes.append(f"{d.info.path.name}: {n}")
    return RecordingInfo(
        files=[d.info for d in datas],
        channels=channels,
        attachment_channels=side,
        metadata=metadata,
        attachments=attachments,
        start_ns=min(starts) if starts else None,
        end_ns=max(ends) if ends else None,
        session=session,
        stats=stats,
        drops=drops,
        notes=notes,
    )
