"""A finalized, indexed copy of a truncated or ``.active`` MCAP file (``softtwin recover``).

:func:`recover` reads the source with the tolerant scanner and writes the same header, schemas,
channels (ids kept), metadata, attachments and every message of every complete, valid chunk, then a
full summary. Complete chunks are copied byte for byte; messages outside chunks are gathered into
uncompressed chunks; a chunk that fails to decompress, its CRC or parsing is skipped and counted.
A definition lost with a skipped chunk is taken from the source's summary, else a placeholder
channel (``softtwin.recovered/channel-<id>``) keeps its messages readable. A ``softtwin.recovery``
metadata record says what was recovered and why reading stopped.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass, field
from datetime import datetime, timezone
from importlib.metadata import version
from pathlib import Path

from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Chunk, Message, Metadata, Schema
from tqdm import tqdm

from ._indexed_writer import IndexedWriter
from .records import (
    MAGIC,
    CorruptRecordError,
    DecodedChunk,
    MessageHead,
    OutputExistsError,
    RecordingError,
    decode_chunk,
    parse_chunk,
    parse_header,
    parse_record,
)
from .scan import RawRecord, RecordScanner, open_mcap
from .summary import read_summary

RECOVERY_METADATA = "softtwin.recovery"


def _softtwin_version() -> str:
    try:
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


def recovery_metadata(r: RecoverReport) -> dict[str, str]:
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


PLACEHOLDER_TOPIC_PREFIX = "softtwin.recovered/"


class Recovery:
    """The state of one recovery: the writer plus what was found and fixed."""

    def __init__(self, writer: IndexedWriter, fallback_schemas: dict, fallback_channels: dict, report: RecoverReport):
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
            schema = Schema(id=schema_id, name=f"unknown (schema {schema_id} lost in a corrupt chunk)",
                            encoding="", data=b"")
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


# Constants that moved with their code, still importable from here.


def default_destination(src: Path) -> Path:
    """``X.mcap.active`` -> ``X.mcap``; ``X.mcap`` -> ``X.recovered.mcap``; else ``NAME.recovered.mcap``."""
    name = src.name
    if name.endswith(".mcap.active"):
        return src.with_name(name[: -len(".active")])
    if name.endswith(".mcap"):
        return src.with_name(name[: -len(".mcap")] + ".recovered.mcap")
    return src.with_name(name + ".recovered.mcap")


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
        header = parse_header(first, src)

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
                writer = IndexedWriter(out)
                writer.start(header)
                rec_state = Recovery(writer, fb_schemas, fb_channels, report)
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
                    except CorruptRecordError as e:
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
                writer.add_metadata(Metadata(name=RECOVERY_METADATA, metadata=recovery_metadata(report)))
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
