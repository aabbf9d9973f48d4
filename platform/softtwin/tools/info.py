"""``softtwin info``: what is in a recording (one file, several, or a split session).

:func:`inspect_recording` gathers, for one timeline made of one or more MCAP files:
the files (size, finalized or not), start, end and duration, every channel (topic,
schema, message encoding, count, mean rate, first and last time), the metadata records
(``softtwin.session``, ``softtwin.stats`` with the drops, any other) and the attachments.
A finalized file is described from its summary section (statistics, chunk, metadata and
attachment indexes, plus the message indexes of the first and last chunks of each
channel for exact first and last times): no full read. A file without a usable summary
(truncated, ``.active``) is scanned record by record, which gives exactly what
``softtwin recover`` would keep, and is flagged "not finalized: run softtwin recover".

:func:`format_info` renders a terminal table, :func:`info_as_dict` a JSON-ready dict.

The recorder writes its session counters so far into ``softtwin.stats`` of every file of
a session: within one session (same ``session_id``) the last file's record is the total
(``*_in_file`` counters are summed); records of different sessions are summed.

The data model is in :mod:`.info_model`, the per-file readers in :mod:`.info_readers`, the
stats merging in :mod:`.info_stats` and the renderers in :mod:`.info_format`; this module
merges the files into one timeline, offers the command line and is the import point.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Iterable

from .info_format import format_info, info_as_dict
from .info_model import (
    NOT_FINALIZED,
    SESSION_METADATA,
    STATS_METADATA,
    AttachmentInfo,
    ChannelInfo,
    DropInfo,
    FileInfo,
    MetadataInfo,
    RecordingInfo,
)
from .info_readers import inspect_file
from .info_stats import collect_drops, merge_stats
from .mcap_files import RecordingError, session_files

# Moved with the renderers, still importable from here.
from .info_format import iso_utc  # noqa: F401

__all__ = [
    "RecordingInfo",
    "FileInfo",
    "ChannelInfo",
    "MetadataInfo",
    "AttachmentInfo",
    "DropInfo",
    "inspect_recording",
    "format_info",
    "info_as_dict",
    "add_arguments",
    "run",
    "NOT_FINALIZED",
]


def _as_paths(paths) -> list[Path]:
    if isinstance(paths, (str, Path)):
        return [Path(paths)]
    return [Path(p) for p in paths]


def inspect_recording(paths: str | Path | Iterable[str | Path]) -> RecordingInfo:
    """Describe one timeline made of one or more MCAP files.

    ``paths``: a file, a manifest ``NAME.session.json``, a session folder, or several of
    them (each resolved with :func:`~softtwin.tools.mcap_files.session_files`; files are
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


# --------------------------------------------------------------------------- CLI


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``softtwin info FILE... [--json]``."""
    parser.description = (
        "Describe a recording: files, duration, channels (count, rate, first/last time), session "
        "metadata, recorder stats with drops, attachments. FILE may be .mcap files, a split-session "
        "manifest NAME.session.json or a session folder; several are shown as one timeline."
    )
    parser.add_argument("paths", nargs="+", type=Path, metavar="FILE",
                        help=".mcap / .mcap.active file, NAME.session.json manifest or session folder")
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")


def run(args: argparse.Namespace) -> int:
    try:
        info = inspect_recording(args.paths)
    except RecordingError as e:
        print(f"softtwin info: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"softtwin info: error: {e.filename or ''}: {e.strerror or e}", file=sys.stderr)
        return 2
    if getattr(args, "json", False):
        print(json.dumps(info_as_dict(info), indent=2))
    else:
        sys.stdout.write(format_info(info))
    return 0
