"""One timeline over the files of a recording session, samples rebuilt exactly.

Each message comes back as the Zenoh sample that was recorded: key, payload,
encoding (from channel metadata `zenoh.encoding`) and attachment (rebuilt
from the channel layout and the `sequence` field, or taken from its
companion record). Latched messages repeated at the head of a split file are
listed in its `softtwin.latched_repeats` metadata and emitted once.
"""

from __future__ import annotations

import heapq
import itertools
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import zenoh
from mcap.reader import make_reader

from softtwin.bus.attachment import SEQ_LAYOUT, seq_attachment
from softtwin.mcapio.records import RecordingError
from softtwin.mcapio.sessions import session_files
from softtwin.record import layout


@dataclass(frozen=True)
class ReplaySample:
    log_time_ns: int
    publish_time_ns: int
    key: str
    payload: bytes
    encoding: str
    attachment: bytes | None
    sequence: int = 0


@dataclass(frozen=True)
class _Channel:
    topic: str
    encoding: str
    attachment_layout: str
    companion: bool


def _channel_of(channel, schema) -> _Channel:
    md = dict(channel.metadata or {})
    companion = channel.topic.startswith(layout.COMPANION_PREFIX)
    encoding = md.get(layout.META_ENCODING)
    if encoding is None:
        if channel.message_encoding == "cdr" and schema is not None:
            encoding = f"application/cdr;{schema.name}"
        elif channel.message_encoding == "json":
            encoding = "application/json"
        else:
            encoding = channel.message_encoding or "zenoh/bytes"
    return _Channel(channel.topic, encoding, md.get(layout.META_ATTACHMENT, layout.ATTACHMENT_NONE), companion)


class _File:
    def __init__(self, path: Path) -> None:
        self.path = path
        self.handle = open(path, "rb")
        try:
            self.reader = make_reader(self.handle)
            summary = self.reader.get_summary()
        except Exception as exc:
            self.handle.close()
            if type(exc).__name__ == "InvalidMagic":
                raise RecordingError(f"{path}: not an MCAP file (wrong magic bytes)") from None
            raise RecordingError(f"{path}: cannot read the index ({type(exc).__name__}); "
                                 f"if the recorder was killed, run `softtwin recover {path}` first") from None
        if summary is None or summary.statistics is None:
            self.handle.close()
            raise RecordingError(f"{path}: not finalized (no summary); run `softtwin recover {path}` first")
        self.summary = summary
        self.channels = {cid: _channel_of(ch, summary.schemas.get(ch.schema_id))
                         for cid, ch in summary.channels.items()}
        self.start_ns = summary.statistics.message_start_time
        self.end_ns = summary.statistics.message_end_time
        self.message_count = sum(n for cid, n in summary.statistics.channel_message_counts.items()
                                 if cid in self.channels and not self.channels[cid].companion)
        self.repeats: set[tuple[str, int, int]] = set()
        for record in self.reader.iter_metadata():
            if record.name == layout.REPEATS_METADATA:
                self.repeats.update((t, int(lt), int(sq)) for t, lt, sq in json.loads(record.metadata["repeats"]))

    def close(self) -> None:
        self.handle.close()


class Timeline:
    """The messages of one or more files (or session manifests) merged by log time."""

    def __init__(self, sources: list[Path], include: tuple[str, ...] = (), exclude: tuple[str, ...] = ()) -> None:
        paths: list[Path] = []
        for src in sources:
            paths.extend(session_files(Path(src)))
        if not paths:
            raise RecordingError("no recording files given")
        self.files = [_File(p) for p in paths]
        self._include = [zenoh.KeyExpr(e) for e in include]
        self._exclude = [zenoh.KeyExpr(e) for e in exclude]
        self._accepted: dict[str, bool] = {}
        self.start_ns = min(f.start_ns for f in self.files)
        self.end_ns = max(f.end_ns for f in self.files)
        self._repeats = set().union(*(f.repeats for f in self.files)) if len(self.files) > 1 else set()

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / 1e9

    @property
    def message_count(self) -> int:
        return sum(f.message_count for f in self.files)

    def topics(self) -> list[str]:
        return sorted({c.topic for f in self.files for c in f.channels.values()
                       if not c.companion and self._accepts(c.topic)})

    def _accepts(self, topic: str) -> bool:
        ok = self._accepted.get(topic)
        if ok is None:
            try:
                ke = zenoh.KeyExpr(topic)
            except Exception:
                ok = False
            else:
                ok = ((not self._include or any(i.intersects(ke) for i in self._include))
                      and not any(x.intersects(ke) for x in self._exclude))
            self._accepted[topic] = ok
        return ok

    def _file_samples(self, f: _File, start_ns: int | None, end_ns: int | None,
                      log_time_order: bool = True) -> Iterator[ReplaySample]:
        pending: dict[tuple[str, int, int], bytes | None] = {}
        for _schema, channel, message in f.reader.iter_messages(
                topics=None, starting_at=start_ns, ending_before=end_ns, log_time_order=log_time_order):
            ch = f.channels[channel.id]
            if ch.companion:
                pending[(ch.topic[len(layout.COMPANION_PREFIX):], message.log_time, message.sequence)] = \
                    layout.decode_companion(message.data)
                continue
            if not self._accepts(ch.topic):
                continue
            ident = (ch.topic, message.log_time, message.sequence)
            if ident in pending:
                attachment = pending.pop(ident)
            elif ch.attachment_layout == SEQ_LAYOUT:
                attachment = seq_attachment(message.sequence)
            else:
                attachment = None
            yield ReplaySample(message.log_time, message.publish_time, ch.topic, message.data, ch.encoding,
                               attachment, message.sequence)

    def samples(self, start_ns: int | None = None, end_ns: int | None = None,
                file_order: bool = False) -> Iterator[ReplaySample]:
        """Every accepted sample with start_ns <= log_time < end_ns, in log-time order; with `file_order`,
        as the files hold them (chunk after chunk, file after file; each channel still in write order),
        which reads about twice as fast for a consumer that does not need one global order (the viewer)."""
        streams = [self._file_samples(f, start_ns, end_ns, not file_order) for f in self.files
                   if (end_ns is None or f.start_ns < end_ns) and (start_ns is None or f.end_ns >= start_ns)]
        if len(streams) == 1:
            merged = streams[0]
        elif file_order:
            merged = itertools.chain.from_iterable(streams)
        else:
            merged = heapq.merge(*streams, key=lambda s: s.log_time_ns)
        if not self._repeats:
            yield from merged
            return
        emitted: set[tuple[str, int, int]] = set()
        for s in merged:
            ident = (s.key, s.log_time_ns, s.sequence)
            if ident in self._repeats:
                if ident in emitted:
                    continue
                emitted.add(ident)
            yield s

    def latest_before(self, t_ns: int) -> list[ReplaySample]:
        """The latest sample of each accepted key with log_time < t_ns (a reverse read through the index)."""
        latest: dict[str, ReplaySample] = {}
        for f in self.files:
            if f.start_ns >= t_ns:
                continue
            for ch in f.channels.values():
                if ch.companion or not self._accepts(ch.topic):
                    continue
                last = self._last_in_file(f, ch, t_ns)
                if last is not None and (ch.topic not in latest or latest[ch.topic].log_time_ns < last.log_time_ns):
                    latest[ch.topic] = last
        return sorted(latest.values(), key=lambda s: s.log_time_ns)

    def _last_in_file(self, f: _File, ch: _Channel, t_ns: int) -> ReplaySample | None:
        """Reading backwards, the main message comes first and its companion (same time) right after."""
        found = None
        companion = layout.companion_topic(ch.topic)
        for _schema, channel, message in f.reader.iter_messages(
                topics=[ch.topic, companion], ending_before=t_ns, log_time_order=True, reverse=True):
            if found is None:
                if channel.topic != ch.topic:
                    continue
                found = message
                continue
            if (channel.topic == companion and message.log_time == found.log_time
                    and message.sequence == found.sequence):
                attachment = layout.decode_companion(message.data)
                return ReplaySample(found.log_time, found.publish_time, ch.topic, found.data, ch.encoding,
                                    attachment, found.sequence)
            break
        if found is None:
            return None
        attachment = seq_attachment(found.sequence) if ch.attachment_layout == SEQ_LAYOUT else None
        return ReplaySample(found.log_time, found.publish_time, ch.topic, found.data, ch.encoding, attachment,
                            found.sequence)

    def session_metadata(self) -> dict[str, str]:
        """The session metadata record of the first file that has one ({} if none or unreadable)."""
        for f in self.files:
            try:
                for record in f.reader.iter_metadata():
                    if record.name == layout.SESSION_METADATA:
                        return dict(record.metadata)
            except Exception:
                continue
        return {}

    def attachments(self) -> list[tuple[str, str, bytes]]:
        """(name, media type, data) of every attachment, once each (splits repeat them)."""
        out, seen = [], set()
        for f in self.files:
            try:
                for att in f.reader.iter_attachments():
                    ident = (att.name, len(att.data), hash(bytes(att.data)))
                    if ident not in seen:
                        seen.add(ident)
                        out.append((att.name, att.media_type, bytes(att.data)))
            except Exception:
                continue
        return out

    def close(self) -> None:
        for f in self.files:
            f.close()
