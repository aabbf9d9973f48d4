"""``softtwin recover``: a finalized, indexed copy of a truncated or ``.active`` MCAP file.

:func:`recover` reads the source record by record (:class:`~softtwin.tools.mcap_files.RecordScanner`)
and writes a new file with the same header, schemas, channels (ids and metadata kept),
metadata records, attachments and every message of every complete, valid chunk, then a
full summary (schemas, channels, statistics, chunk, attachment and metadata indexes) and
footer. Complete chunks are copied byte for byte, so their compression is kept; messages
found outside chunks are gathered into uncompressed chunks. A chunk that fails to
decompress, fails its CRC or does not parse is skipped and counted; reading goes on while
the record framing holds and stops cleanly at the first truncated or implausible record.

If a skipped chunk held the definition of a schema or channel used later, the definition
is taken from the source's summary when the source has one; otherwise a placeholder is
written (channel topic ``softtwin.recovered/channel-<id>``, no schema) so that the
messages are kept and every reader opens the file.

A metadata record ``softtwin.recovery`` records the source name, the number of messages
recovered, the bytes that could not be read and why reading stopped.
"""

from __future__ import annotations

import argparse
import os
import struct
import sys
import zlib
from collections import defaultdict
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import BinaryIO

from mcap._chunk_builder import ChunkBuilder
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
from tqdm import tqdm

from .mcap_files import (
    MAGIC,
    CorruptRecord,
    DecodedChunk,
    MessageHead,
    OutputExistsError,
    RawRecord,
    RecordingError,
    RecordScanner,
    compress,
    decode_chunk,
    open_mcap,
    opcode_name,
    parse_chunk,
    parse_record,
    read_summary,
)

__all__ = ["RecoverReport", "recover", "default_destination", "add_arguments", "run", "RECOVERY_METADATA"]

RECOVERY_METADATA = "softtwin.recovery"
PLACEHOLDER_TOPIC_PREFIX = "softtwin.recovered/"
#: size of the chunks built for messages found outside chunks
LOOSE_CHUNK_SIZE = 256 * 1024


def _softtwin_version() -> str:
    try:
        from importlib.metadata import version

        return version("softtwin")
    except Exception:
        return "unknown"


@dataclass
class RecoverReport:
    """What :func:`recover` did."""

    src: Path
    dst: Path
    messages: int
    channels: int
    chunks_ok: int
    chunks_bad: int
    #: bytes of the source that could be read (framed); the rest could not be read
    bytes_read: int
    bytes_total: int
    stop_reason: str
    schemas: int = 0
    metadata: int = 0
    attachments: int = 0
    #: corrupt records other than chunks that were skipped
    records_skipped: int = 0
    #: bytes inside the readable part that were skipped (bad chunks and records)
    bytes_skipped: int = 0
    #: schemas/channels synthesized for definitions lost in skipped chunks
    placeholders: int = 0
    #: schemas/channels taken from the source's summary because their record was lost
    restored_from_summary: int = 0
    #: chunks whose content was intact (CRC) but whose compressed form readers reject:
    #: re-encoded with the same compression
    chunks_reencoded: int = 0
    #: the source was already a complete, finalized file
    source_complete: bool = False
    #: one line per skipped chunk or record: "offset N: why"
    problems: list[str] = field(default_factory=list)

    @property
    def bytes_unread(self) -> int:
        return self.bytes_total - self.bytes_read

    def summary_line(self) -> str:
        def n(k: int, word: str) -> str:
            return f"{k} {word}{'' if k == 1 else 's'}"

        s = (
            f"{self.src.name} -> {self.dst}: {n(self.messages, 'message')} on {n(self.channels, 'channel')}, "
            f"{n(self.chunks_ok, 'chunk')}"
        )
        if self.chunks_bad:
            s += f" ({n(self.chunks_bad, 'corrupt chunk')} skipped)"
        if self.records_skipped:
            s += f" ({n(self.records_skipped, 'corrupt record')} skipped)"
        if self.source_complete:
            s += "; the source was finalized"
        elif self.bytes_unread:
            s += f"; {self.bytes_unread} of {self.bytes_total} bytes unreadable: {self.stop_reason}"
        else:
            s += f"; every byte read ({self.stop_reason})"
        return s


def default_destination(src: Path) -> Path:
    """``X.mcap.active`` -> ``X.mcap``; ``X.mcap`` -> ``X.recovered.mcap``; else ``NAME.recovered.mcap``."""
    name = src.name
    if name.endswith(".mcap.active"):
        return src.with_name(name[: -len(".active")])
    if name.endswith(".mcap"):
        return src.with_name(name[: -len(".mcap")] + ".recovered.mcap")
    return src.with_name(name + ".recovered.mcap")


# --------------------------------------------------------------------------- writer


def _record_bytes(rec) -> bytes:
    rb = RecordBuilder()
    rec.write(rb)
    return rb.end()


class _IndexedWriter:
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
        self._loose = ChunkBuilder()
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
        self._loose.add_message(msg)
        self._note_message(msg)
        if self._loose.count >= LOOSE_CHUNK_SIZE:
            self.flush_loose()

    def flush_loose(self) -> None:
        b = self._loose
        if b.num_messages == 0:
            return
        data = b.end()
        chunk = Chunk(
            compression="",
            data=data,
            message_start_time=b.message_start_time,
            message_end_time=b.message_end_time,
            uncompressed_crc=zlib.crc32(data),
            uncompressed_size=len(data),
        )
        index = {cid: list(mi.records) for cid, mi in b.message_indices.items()}
        b.reset()
        self._write_chunk(_record_bytes(chunk), chunk, index)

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
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + begin, group_length=rb.count - begin))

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
        self._write(_record_bytes(Footer(summary_start=summary_start, summary_offset_start=summary_offset_start, summary_crc=crc)))
        self._write(MAGIC)


# --------------------------------------------------------------------------- recover


class _Recovery:
    """The state of one recovery: the writer plus what was found and fixed."""

    def __init__(self, writer: _IndexedWriter, fallback_schemas: dict, fallback_channels: dict, report: RecoverReport):
        self.w = writer
        self.fallback_schemas = fallback_schemas
        self.fallback_channels = fallback_channels
        self.report = report

    def _ensure_schema(self, schema_id: int, pending: list, defined: set) -> None:
        if schema_id == 0 or schema_id in self.w.schemas or schema_id in defined:
            return
        schema = self.fallback_schemas.get(schema_id)
        if schema is not None:
            self.report.restored_from_summary += 1
        else:
            schema = Schema(id=schema_id, name=f"unknown (schema {schema_id} lost in a corrupt chunk)", encoding="", data=b"")
            self.report.placeholders += 1
        pending.append(schema)
        defined.add(schema_id)

    def _ensure_channel(self, channel_id: int, pending: list, defined_schemas: set, defined_channels: set) -> None:
        if channel_id in self.w.channels or channel_id in defined_channels:
            return
        channel = self.fallback_channels.get(channel_id)
        if channel is not None:
            self.report.restored_from_summary += 1
        else:
            channel = Channel(
                id=channel_id,
                topic=f"{PLACEHOLDER_TOPIC_PREFIX}channel-{channel_id}",
                message_encoding="application/octet-stream",
                schema_id=0,
                metadata={
                    "softtwin.payload": "unknown",
                    "softtwin.recovery": "placeholder: the channel record was lost in a corrupt chunk",
                },
            )
            self.report.placeholders += 1
        self._ensure_schema(channel.schema_id, pending, defined_schemas)
        pending.append(channel)
        defined_channels.add(channel_id)

    def _write_pending(self, pending: list) -> None:
        for rec in pending:
            if isinstance(rec, Schema):
                self.w.add_schema(rec, write=True)
            else:
                self.w.add_channel(rec, write=True)

    def chunk(self, raw: RawRecord, chunk: Chunk, decoded: DecodedChunk) -> None:
        records = decoded.records
        pending: list = []
        schemas: set[int] = set()
        channels: set[int] = set()
        for _, rec in records:
            if isinstance(rec, Schema):
                schemas.add(rec.id)
            elif isinstance(rec, Channel):
                self._ensure_schema(rec.schema_id, pending, schemas)
                channels.add(rec.id)
            elif isinstance(rec, MessageHead):
                self._ensure_channel(rec.channel_id, pending, schemas, channels)
        self._write_pending(pending)
        for _, rec in records:
            if isinstance(rec, Schema):
                self.w.add_schema(rec, write=False)
            elif isinstance(rec, Channel):
                self.w.add_channel(rec, write=False)
        self.w.add_chunk(raw, chunk, decoded)

    def top_level(self, rec) -> None:
        w = self.w
        if isinstance(rec, Schema):
            if rec.id != 0 and rec.id not in w.schemas:
                w.add_schema(rec, write=True)
        elif isinstance(rec, Channel):
            if rec.id not in w.channels:
                pending: list = []
                self._ensure_schema(rec.schema_id, pending, set())
                self._write_pending(pending)
                w.add_channel(rec, write=True)
        elif isinstance(rec, Message):
            if rec.channel_id not in w.channels:
                pending = []
                self._ensure_channel(rec.channel_id, pending, set(), set())
                w.flush_loose()
                self._write_pending(pending)
            w.add_loose_message(rec)
        elif isinstance(rec, Metadata):
            w.add_metadata(rec)
        elif isinstance(rec, Attachment):
            w.add_attachment(rec)
        # indexes, statistics, summary offsets: rebuilt, not copied


def _check_destination(src: Path, dst: Path) -> None:
    try:
        same = src.resolve() == dst.resolve()
    except OSError:
        same = False
    if same:
        raise OutputExistsError(f"{dst}: is the source file itself; pass another output")
    if dst.exists():
        raise OutputExistsError(f"{dst}: already exists; not overwriting it (remove it or pass another output)")
    if not dst.parent.is_dir():
        raise RecordingError(f"{dst.parent}: no such folder for the output")


def _install(tmp: Path, dst: Path) -> None:
    """Move the finished temporary file to ``dst`` without ever overwriting."""
    try:
        os.link(tmp, dst)
    except FileExistsError:
        raise OutputExistsError(f"{dst}: appeared while recovering; not overwriting it") from None
    except OSError:  # no hard links on this file system
        if dst.exists():
            raise OutputExistsError(f"{dst}: appeared while recovering; not overwriting it") from None
        os.replace(tmp, dst)
        return
    tmp.unlink()


def recover(src: str | Path, dst: str | Path | None = None, progress: bool = False) -> RecoverReport:
    """Write a finalized, indexed copy of ``src`` (truncated, ``.active`` or complete).

    ``dst`` defaults to :func:`default_destination` (``X.mcap.active`` -> ``X.mcap``,
    ``X.mcap`` -> ``X.recovered.mcap``); an existing ``dst`` is never overwritten
    (:class:`OutputExistsError`). ``progress`` shows a tqdm bar over the source bytes on
    stderr. Raises :class:`RecordingError` if ``src`` is not MCAP or holds no complete
    header record (nothing to recover).
    """
    src = Path(src)
    dst = default_destination(src) if dst is None else Path(dst)
    _check_destination(src, dst)
    f, size = open_mcap(src)
    with f:
        scanner = RecordScanner(f, size)
        records = iter(scanner)
        first = next(records, None)
        if first is None:
            if size == len(MAGIC):
                raise RecordingError(f"{src}: holds only the MCAP magic, no records: nothing to recover")
            raise RecordingError(f"{src}: nothing to recover: {scanner.stop_reason}")
        if first.opcode != Opcode.HEADER:
            raise RecordingError(
                f"{src}: not a valid MCAP file: the first record is a {opcode_name(first.opcode)}, not a Header"
            )
        try:
            header = parse_record(first.opcode, first.body)
        except CorruptRecord as e:
            raise RecordingError(f"{src}: corrupt MCAP header record ({e})") from None

        # Definitions lost in a corrupt chunk can come back from the source's summary.
        found = read_summary(f, size)
        fb_schemas = dict(found.summary.schemas) if found.summary else {}
        fb_channels = dict(found.summary.channels) if found.summary else {}
        f.seek(first.offset + first.size)

        report = RecoverReport(
            src=src, dst=dst, messages=0, channels=0, chunks_ok=0, chunks_bad=0,
            bytes_read=0, bytes_total=size, stop_reason="",
        )
        tmp = dst.with_name(f".{dst.name}.{os.getpid()}.tmp")
        ok = False
        try:
            with open(tmp, "wb") as out, tqdm(
                total=size, unit="B", unit_scale=True, unit_divisor=1024, desc=f"recover {src.name}",
                disable=not progress, file=sys.stderr, leave=False, mininterval=0.25, dynamic_ncols=True,
            ) as bar:
                writer = _IndexedWriter(out)
                writer.start(header)
                rec_state = _Recovery(writer, fb_schemas, fb_channels, report)
                done = first.offset + first.size
                bar.update(done)
                shown = done
                in_summary = False
                for raw in records:
                    done = raw.offset + raw.size
                    if done - shown >= (1 << 20):
                        bar.update(done - shown)
                        shown = done
                    if in_summary:
                        continue  # the old summary is rebuilt, only its framing is checked
                    op = raw.opcode
                    if op == Opcode.DATA_END:
                        in_summary = True
                        continue
                    if op >= 0x80:
                        writer.add_raw(raw)
                        continue
                    try:
                        if op == Opcode.CHUNK:
                            chunk = parse_chunk(raw.body)
                            decoded = decode_chunk(chunk)
                            rec_state.chunk(raw, chunk, decoded)
                            report.chunks_ok += 1
                            continue
                        rec = parse_record(op, raw.body)
                    except CorruptRecord as e:
                        if op == Opcode.CHUNK:
                            report.chunks_bad += 1
                        else:
                            report.records_skipped += 1
                        report.bytes_skipped += raw.size
                        report.problems.append(f"offset {raw.offset}: {e}")
                        continue
                    if op == Opcode.HEADER:
                        report.records_skipped += 1
                        report.problems.append(f"offset {raw.offset}: a second Header record, skipped")
                        continue
                    rec_state.top_level(rec)
                bar.update(scanner.stop_offset - shown)

                report.bytes_read = scanner.stop_offset
                report.source_complete = scanner.complete
                report.stop_reason = scanner.stop_reason
                if scanner.complete and not in_summary:
                    report.stop_reason = "complete (footer and closing magic present, but no DataEnd record)"
                writer.flush_loose()
                report.messages = writer.message_count
                report.channels = len(writer.channels)
                report.schemas = len(writer.schemas)
                report.metadata = len(writer.metadata_indexes)
                report.attachments = len(writer.attachment_indexes)
                report.chunks_reencoded = writer.reencoded
                writer.add_metadata(Metadata(name=RECOVERY_METADATA, metadata=_recovery_metadata(report)))
                writer.finish()
                out.flush()
                os.fsync(out.fileno())
            _install(tmp, dst)
            ok = True
        finally:
            if not ok:
                try:
                    tmp.unlink()
                except FileNotFoundError:
                    pass
    return report


def _recovery_metadata(r: RecoverReport) -> dict[str, str]:
    return {
        "source": r.src.name,
        "source_bytes": str(r.bytes_total),
        "messages": str(r.messages),
        "channels": str(r.channels),
        "chunks_ok": str(r.chunks_ok),
        "chunks_bad": str(r.chunks_bad),
        "chunks_reencoded": str(r.chunks_reencoded),
        "unread_bytes": str(r.bytes_unread),
        "skipped_bytes": str(r.bytes_skipped),
        "records_skipped": str(r.records_skipped),
        "placeholders": str(r.placeholders),
        "restored_from_summary": str(r.restored_from_summary),
        "source_complete": "true" if r.source_complete else "false",
        "stop_reason": r.stop_reason,
        "recovered_at": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "tool": f"softtwin {_softtwin_version()} recover",
    }


# --------------------------------------------------------------------------- CLI


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``softtwin recover FILE... [-o OUT] [-q]``."""
    parser.description = (
        "Write a finalized, indexed copy of a truncated or .active MCAP recording: every complete "
        "chunk, the schemas, channels, metadata and attachments, plus a 'softtwin.recovery' metadata "
        "record. X.mcap.active becomes X.mcap, X.mcap becomes X.recovered.mcap; never overwrites."
    )
    parser.add_argument("files", nargs="+", type=Path, metavar="FILE", help="MCAP file(s) to recover")
    parser.add_argument("-o", "--output", type=Path, default=None, metavar="OUT",
                        help="output file (only with a single FILE)")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress bar, no summary line")


def run(args: argparse.Namespace) -> int:
    files: list[Path] = list(args.files)
    output = getattr(args, "output", None)
    quiet = getattr(args, "quiet", False)
    if output is not None and len(files) > 1:
        print("softtwin recover: error: -o/--output needs a single FILE", file=sys.stderr)
        return 2
    status = 0
    for src in files:
        try:
            report = recover(src, output, progress=not quiet and sys.stderr.isatty())
        except RecordingError as e:
            print(f"softtwin recover: error: {e}", file=sys.stderr)
            status = 2
            continue
        except OSError as e:
            print(f"softtwin recover: error: {src}: {e.strerror or e}", file=sys.stderr)
            status = 2
            continue
        if not quiet:
            print(report.summary_line())
            for p in report.problems[:10]:
                print(f"  skipped at {p}")
            if len(report.problems) > 10:
                print(f"  ... and {len(report.problems) - 10} more")
    return status
