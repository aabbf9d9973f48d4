"""The session writer: MCAP files of one session, owned by one thread.

Pure file logic, no Zenoh: the recorder thread hands it received samples.
Bounded loss on a crash: the open chunk is closed, flushed and fsynced every
`flush_interval_s`, so a `kill -9` loses at most the samples received in the
last flush interval plus those still queued. A full disk never leaves a file
that cannot be read: before the free space falls below what finalizing needs
(the open chunk, the write buffer, the summary and `disk_reserve_bytes`),
`write` raises DiskFullError and the file can still be finished.
"""

from __future__ import annotations

import errno
import json
import logging
import os
import struct
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from operator import itemgetter
from pathlib import Path
from typing import NamedTuple

from mcap.writer import CompressionType

from softtwin.bus.attachment import SEQ_LAYOUT, SEQ_MAGIC, SEQ_MODULO, parse_seq
from softtwin.errors import ConfigError, SofttwinError
from softtwin.mcapio.batch_writer import BatchWriter
from softtwin.record import layout
from softtwin.record.files import SessionPaths, active, fsync_dir, open_locked, write_manifest
from softtwin.record.resume import Resume, find_unfinished

log = logging.getLogger(__name__)

COMPRESSIONS = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
_HANDLE_BUFFER = 1 << 20
_unpack_seq = struct.Struct("<I").unpack_from
_SPACE_CHECK_BYTES = 64 * 1024  # free space is looked at after this many payload bytes (statvfs: ~1 us)
#: the mcap library's own default. The writer keeps a chunk index per chunk of the open file: at 10 robots
#: a 5-minute file held 17 MiB of them with 256 KiB chunks, 6 MiB with 1 MiB (3 % smaller, 6 % less CPU)
DEFAULT_CHUNK_SIZE_BYTES = 1 << 20


@dataclass(frozen=True)
class WriterConfig:
    output: Path
    split_size_bytes: int | None = None
    split_duration_s: float | None = None
    compression: str = "zstd"
    chunk_size_bytes: int = DEFAULT_CHUNK_SIZE_BYTES
    flush_interval_s: float = 1.0
    fsync: bool = True
    #: continue an unfinished session with this output (its recorder died) instead of refusing the name
    resume: bool = False
    #: kept free beyond what finalizing needs; writing stops before the disk gets fuller
    disk_reserve_bytes: int = 1 << 20

    def __post_init__(self) -> None:
        if self.compression not in COMPRESSIONS:
            raise ConfigError(f"compression must be one of {', '.join(COMPRESSIONS)}, got {self.compression!r}")
        if self.split_size_bytes is not None and self.split_size_bytes < 64 * 1024:
            raise ConfigError("split size must be at least 64 KiB")
        if self.split_duration_s is not None and self.split_duration_s <= 0:
            raise ConfigError("split duration must be positive")
        if not 1024 <= self.chunk_size_bytes <= 64 * 1024 * 1024:
            raise ConfigError("chunk size must be between 1 KiB and 64 MiB")
        if not 0 < self.flush_interval_s <= 60:
            raise ConfigError("flush interval must be in (0, 60] s")
        if self.disk_reserve_bytes < 0:
            raise ConfigError("disk reserve must not be negative")

    @property
    def splits(self) -> bool:
        return self.split_size_bytes is not None or self.split_duration_s is not None


class Received(NamedTuple):
    """One Zenoh sample as the receive callback saw it (a tuple: built per message on the hot path).
    Plain Python values only: it waits in the recorder's queue, where a Zenoh object would keep the
    receive buffer it points into alive."""

    log_time_ns: int
    key: str
    payload: bytes
    encoding: str
    attachment: bytes | None
    publish_time_ns: int
    #: the publishing session's HLC id, on the samples the clock offsets are measured with (else None)
    source_id: str | None = None


class TypeChangedError(SofttwinError, ValueError):
    """A sample whose encoding differs from the one its channel was created with."""


class DiskFullError(SofttwinError, OSError):
    """Writing more would leave too little room to finalize the file (errno ENOSPC)."""

    def __init__(self, folder: Path, free_bytes: int, needed_bytes: int) -> None:
        super().__init__(errno.ENOSPC, f"disk full (ENOSPC): {free_bytes / 1e6:.2f} MB free in {folder}, "
                                       f"{needed_bytes / 1e6:.2f} MB needed to write on and still finalize")
        self.free_bytes = free_bytes
        self.needed_bytes = needed_bytes


@dataclass
class _OpenFile:
    path: Path
    handle: object
    writer: BatchWriter
    opened_monotonic: float
    channel_ids: dict[str, int] = field(default_factory=dict)
    schema_ids: dict[str, int] = field(default_factory=dict)
    messages: int = 0
    payload_bytes: int = 0
    flushes: int = 0
    #: per key whose samples take the batch path in this file: (channel id, the channel's Zenoh encoding)
    fast: dict[str, tuple[int, str]] = field(default_factory=dict)
    fast_keys: dict[int, str] = field(default_factory=dict)


class SessionWriter:
    """Writes received samples into the session's current file; splits, flushes, finalizes."""

    def __init__(self, config: WriterConfig, registry, session_id: str, session_metadata: dict[str, str],
                 attachments: list[tuple[str, str, bytes]] = (), latched: callable = lambda key: False) -> None:
        self.config = config
        self.paths = SessionPaths(config.output, config.splits)
        self.paths.folder.mkdir(parents=True, exist_ok=True)
        resume: Resume | None = find_unfinished(self.paths) if config.resume else None
        if resume is None:
            self.paths.check_free()
        else:
            session_id = resume.session_id
            session_metadata = dict(session_metadata, resumed_at_split=str(resume.next_index))
        self.resumed = resume
        self._registry = registry
        self.session_id = session_id
        self._session_metadata = dict(session_metadata)
        self._attachments = list(attachments)
        self._is_latched = latched
        self._channels: dict[str, layout.ChannelSpec] = {}
        self._channel_counters: Counter[str] = Counter()
        self._latched_last: dict[str, tuple[Received, int]] = {}
        self._latched_keys: dict[str, bool] = {}
        self.written: Counter[str] = Counter()
        self.type_changes: Counter[str] = Counter()
        self.written_total = 0
        self.batch_consumed = 0
        self.type_changes_total = 0
        self.bytes_written_closed = 0
        # sequence numbers seen per key: a jump forward is a gap (samples lost before the recorder)
        self._last_seq: dict[str, int] = dict(resume.last_seq) if resume else {}
        self.sequence_gaps: Counter[str] = Counter()
        self.sequence_restarts: Counter[str] = Counter()
        self._schema_bytes = 0
        self._unchecked_bytes = 0
        self.files: list[Path] = list(resume.files) if resume else []
        self._index = 0
        self._file: _OpenFile | None = None
        self._last_flush = time.monotonic()
        self._open(resume.next_index if resume else 0)

    # -- files -------------------------------------------------------------
    def _open(self, index: int) -> None:
        final = self.paths.file(index)
        path = active(final)
        self._check_space(0, path.parent)
        handle = open_locked(path)
        writer = BatchWriter(handle, chunk_size=self.config.chunk_size_bytes,
                        compression=COMPRESSIONS[self.config.compression])
        writer.start(profile="ros2", library=f"softtwin {_version()}")
        self._file = _OpenFile(path, handle, writer, time.monotonic())
        self._index = index
        meta = dict(self._session_metadata, split_index=str(index), session_id=self.session_id,
                    clocks=layout.CLOCKS)
        writer.add_metadata(layout.SESSION_METADATA, meta)
        now = time.time_ns()
        for name, media_type, data in self._attachments:
            writer.add_attachment(create_time=now, log_time=now, name=name, media_type=media_type, data=data)
        repeats = [[rec.key, rec.log_time_ns, self._write_message(rec, seq)]
                   for rec, seq in list(self._latched_last.values())]
        if repeats:
            writer.add_metadata(layout.REPEATS_METADATA, {"repeats": json.dumps(repeats)})
        self._file_flush()
        if self.config.splits or index > 0:
            write_manifest(self.paths, self.session_id, self.files + [final], finished=False)

    def _close(self, stats: dict[str, str]) -> Path:
        f = self._file
        assert f is not None
        f.writer.add_metadata(layout.STATS_METADATA, dict(stats, messages_in_file=str(f.messages)))
        f.writer.finish()
        f.handle.flush()
        os.fsync(f.handle.fileno())
        final = Path(str(f.path)[: -len(".active")])
        os.rename(f.path, final)
        f.handle.close()
        fsync_dir(final.parent)
        self.bytes_written_closed += final.stat().st_size
        self.files.append(final)
        self._file = None
        return final

    def split(self, stats: dict[str, str]) -> Path:
        """Finalize the current file and open the next split; returns the finished file."""
        done = self._close(stats)
        self._open(self._index + 1)
        return done

    def finish(self, stats: dict[str, str]) -> list[Path]:
        """Finalize the last file and the manifest; returns every file of the session."""
        if self._file is not None:
            self._close(stats)
        if len(self.files) > 1 or self.config.splits:
            write_manifest(self.paths, self.session_id, self.files, finished=True)
        return list(self.files)

    @property
    def current_path(self) -> Path | None:
        return self._file.path if self._file else None

    @property
    def current_bytes(self) -> int:
        return self._file.handle.tell() if self._file else 0

    # -- messages ----------------------------------------------------------
    def write(self, rec: Received, check_space: bool = True) -> None:
        """Write one sample; raises TypeChangedError if its encoding differs from its channel's."""
        key = rec.key
        spec = self._channels.get(key)
        if spec is None:
            layout_name = layout.attachment_layout_of(rec.attachment, parse_seq)
            spec = layout.resolve_channel(key, rec.encoding, layout_name, self._registry)
            self._channels[key] = spec
            self._latched_keys[key] = self._is_latched(key)
        elif spec.zenoh_encoding != rec.encoding:
            self.type_changes[key] += 1
            self.type_changes_total += 1
            raise TypeChangedError(f"{key}: encoding {rec.encoding!r} differs from the channel's "
                              f"{spec.zenoh_encoding!r}; sample refused")
        size = len(rec.payload)
        if check_space:
            self._note_incoming(size)
        seq = self._write_message(rec)
        self._file.payload_bytes += size
        if self._latched_keys[key]:
            self._latched_last[key] = (rec, seq)
        self.written[key] += 1
        self.written_total += 1

    def _note_incoming(self, payload_bytes: int) -> None:
        """Look at the free space once `_SPACE_CHECK_BYTES` have come in since the last look."""
        self._unchecked_bytes += payload_bytes
        if self._unchecked_bytes >= _SPACE_CHECK_BYTES:
            self._check_space(self._unchecked_bytes)
            self._unchecked_bytes = 0

    def write_batch(self, batch: Sequence[Received], payload_bytes: int | None = None) -> None:
        """Write samples in order. The common case (a channel already in this file, a softtwin sequence
        attachment, the channel's encoding, not latched) goes to the mcap writer in one `add_messages`
        call; anything else takes `write`, in its place. The free space is looked at once for the whole
        batch, before any of it is written. A refused sample (type change) is logged and skipped; an
        OSError propagates with `batch_consumed` saying how many samples were dealt with."""
        f = self._file
        fast = f.fast
        last_seq = self._last_seq
        pending: list[tuple[int, int, bytes, int, int]] = []
        self.batch_consumed = 0
        self._note_incoming(sum(len(rec[2]) for rec in batch) if payload_bytes is None else payload_bytes)
        for rec in batch:
            key = rec[1]
            route = fast.get(key)
            att = rec[4]
            if route is not None and rec[3] == route[1] and att is not None and att[:4] == SEQ_MAGIC \
                    and len(att) == 8:
                seq = _unpack_seq(att, 4)[0]
                last = last_seq.get(key)
                last_seq[key] = seq
                if last is not None and seq != last + 1:
                    self._note_step(key, last, seq)
                pending.append((route[0], rec[0], rec[2], rec[5], seq))
                continue
            self._add_pending(pending)
            try:
                self.write(rec, check_space=False)
            except TypeChangedError as exc:
                log.warning("%s", exc)
            self.batch_consumed += 1
            spec = self._channels.get(key)
            channel_id = f.channel_ids.get(key)
            if (channel_id is not None and spec.attachment_layout == SEQ_LAYOUT and not self._latched_keys[key]
                    and key not in fast):
                fast[key] = (channel_id, spec.zenoh_encoding)
                f.fast_keys[channel_id] = key
        self._add_pending(pending)

    def _add_pending(self, pending: list) -> None:
        """Hand the batch path's samples to the mcap writer; counted as written once it took them."""
        if not pending:
            return
        f = self._file
        f.writer.add_messages(pending)
        n = len(pending)
        f.messages += n
        f.payload_bytes += sum(len(m[2]) for m in pending)
        self.written_total += n
        self.batch_consumed += n
        keys = f.fast_keys
        for channel_id, count in Counter(map(itemgetter(0), pending)).items():
            self.written[keys[channel_id]] += count
        pending.clear()

    def _write_message(self, rec: Received, seq: int | None = None) -> int:
        """The hot path of the writer thread (about 4 us, mostly the mcap library's add_message)."""
        f = self._file
        key, att = rec.key, rec.attachment
        spec = self._channels[key]
        channel_id = f.channel_ids.get(key)
        if channel_id is None:
            channel_id = self._register(f, spec)
        own_seq = parse_seq(att) if att is not None else None
        if seq is None:
            seq = own_seq
            if own_seq is not None:
                self._note_seq(key, own_seq)
        if seq is None:
            seq = self._channel_counters[key] % SEQ_MODULO
            self._channel_counters[key] += 1
        if own_seq is not None:
            rebuildable = spec.attachment_layout == SEQ_LAYOUT
        else:
            rebuildable = att is None and spec.attachment_layout == layout.ATTACHMENT_NONE
        if not rebuildable:
            companion = layout.companion_topic(key)
            companion_id = f.channel_ids.get(companion)
            if companion_id is None:
                companion_id = f.writer.register_channel(companion, layout.COMPANION_ENCODING, 0)
                f.channel_ids[companion] = companion_id
            f.writer.add_message(companion_id, rec.log_time_ns, layout.encode_companion(att),
                                 rec.publish_time_ns, seq)
        f.writer.add_message(channel_id, rec.log_time_ns, rec.payload, rec.publish_time_ns, seq)
        f.messages += 1
        return seq

    def _note_seq(self, key: str, seq: int) -> None:
        """Count the numbers skipped since the key's previous sample; a step back is a restarted publisher."""
        last = self._last_seq.get(key)
        self._last_seq[key] = seq
        if last is not None:
            self._note_step(key, last, seq)

    def _note_step(self, key: str, last: int, seq: int) -> None:
        step = (seq - last) % SEQ_MODULO
        if 1 < step < SEQ_MODULO // 2:
            self.sequence_gaps[key] += step - 1
        elif step != 1:
            self.sequence_restarts[key] += 1

    def _register(self, f: _OpenFile, spec: layout.ChannelSpec) -> int:
        schema_id = 0
        if spec.schema_name is not None:
            schema_id = f.schema_ids.get(spec.schema_name, 0)
            if not schema_id:
                schema_id = f.writer.register_schema(spec.schema_name, "ros2msg", spec.schema_text.encode())
                self._schema_bytes += len(spec.schema_text)
                f.schema_ids[spec.schema_name] = schema_id
        channel_id = f.writer.register_channel(spec.topic, spec.message_encoding, schema_id, spec.metadata())
        f.channel_ids[spec.topic] = channel_id
        return channel_id

    # -- time-driven work ----------------------------------------------------
    def due_split(self) -> bool:
        f = self._file
        if f is None or f.messages == 0:
            return False
        if self.config.split_size_bytes is not None and self.current_bytes >= self.config.split_size_bytes:
            return True
        return (self.config.split_duration_s is not None
                and time.monotonic() - f.opened_monotonic >= self.config.split_duration_s)

    def flush_due_in_s(self, now_monotonic: float) -> float:
        """Seconds until the next flush is due (0 when it is)."""
        return max(0.0, self._last_flush + self.config.flush_interval_s - now_monotonic)

    def flush_if_due(self, now_monotonic: float) -> bool:
        if now_monotonic - self._last_flush < self.config.flush_interval_s:
            return False
        self._file_flush()
        return True

    def finish_reserve_bytes(self) -> int:
        """Bytes finalizing may still write: the open chunk, the write buffer, the summary, the reserve."""
        f = self._file
        chunks = 1 + (f.payload_bytes // self.config.chunk_size_bytes + f.flushes if f else 0)
        summary = 64 * 1024 + self._schema_bytes + chunks * (96 + 16 * max(1, len(self._channels)))
        return self.config.chunk_size_bytes + _HANDLE_BUFFER + summary + self.config.disk_reserve_bytes

    def _check_space(self, incoming_bytes: int, folder: Path | None = None) -> None:
        folder = folder or self.paths.folder
        st = os.statvfs(folder)
        free = st.f_bavail * st.f_frsize
        needed = incoming_bytes + self.finish_reserve_bytes()
        if free < needed:
            raise DiskFullError(folder, free, needed)

    def _file_flush(self) -> None:
        f = self._file
        f.flushes += 1
        f.writer.flush()
        if self.config.fsync:
            os.fsync(f.handle.fileno())
        self._last_flush = time.monotonic()


def _version() -> str:
    try:
        return version("softtwin")
    except PackageNotFoundError:
        return "unknown"
