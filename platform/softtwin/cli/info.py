"""``softtwin info``: what is in a recording, as a terminal table or JSON.

Presentation only (sizes, times, alignment); the reading is :mod:`softtwin.mcapio.inspection`.
"""

from __future__ import annotations

import argparse
import json
import sys
from datetime import datetime, timedelta, timezone
from pathlib import Path

from softtwin.mcapio.inspection import (
    NOT_FINALIZED,
    SESSION_METADATA,
    STATS_METADATA,
    ChannelInfo,
    RecordingInfo,
    inspect_recording,
)
from softtwin.mcapio.records import RecordingError

_EPOCH = datetime(1970, 1, 1, tzinfo=timezone.utc)


def iso_utc(ns: int | None) -> str | None:
    """Nanoseconds since the Unix epoch as ``YYYY-MM-DDTHH:MM:SS.ffffffZ``."""
    if ns is None:
        return None
    try:
        return (_EPOCH + timedelta(microseconds=ns // 1000)).strftime("%Y-%m-%dT%H:%M:%S.%fZ")
    except OverflowError:
        return f"{ns} ns"


def _size(n: int) -> str:
    x = float(n)
    for unit in ("B", "KiB", "MiB", "GiB"):
        if x < 1024 or unit == "GiB":
            return f"{int(x)} {unit}" if unit == "B" else f"{x:.1f} {unit}"
        x /= 1024
    return f"{n} B"


def _table(headers: list[str], rows: list[list[str]], right: set[int] = frozenset()) -> list[str]:
    widths = [len(h) for h in headers]
    for r in rows:
        for i, cell in enumerate(r):
            widths[i] = max(widths[i], len(cell))

    def line(cells: list[str]) -> str:
        out = [c.rjust(widths[i]) if i in right else c.ljust(widths[i]) for i, c in enumerate(cells)]
        return ("  " + "  ".join(out)).rstrip()

    return [line(headers)] + [line(r) for r in rows]


def _short(v: str, n: int = 72) -> str:
    v = v.replace("\n", " ")
    return v if len(v) <= n else v[: n - 1] + f"… ({len(v)} chars)"


def _rel(ns: int | None, start: int | None) -> str:
    if ns is None or start is None:
        return "-"
    return f"+{(ns - start) / 1e9:.3f} s"


def format_info(info: RecordingInfo) -> str:
    """A readable multi-line description for the terminal."""
    out: list[str] = []
    state = "finalized" if info.finalized else NOT_FINALIZED.upper()
    out.append(f"Recording: {len(info.files)} file{'s' if len(info.files) != 1 else ''}, {_size(info.size)}, {state}")
    rows = []
    for fi in info.files:
        if fi.finalized:
            st = "finalized" + ("" if fi.indexed else " (scanned)")
        else:
            st = NOT_FINALIZED
            if fi.unreadable_bytes:
                st += f" ({fi.unreadable_bytes} bytes unreadable: {fi.stop_reason})"
        if fi.chunks_bad:
            st += f", {fi.chunks_bad} corrupt chunks"
        rows.append([str(fi.path), _size(fi.size), str(fi.messages), st])
    out += _table(["file", "size", "messages", "state"], rows, right={1, 2})
    out.append("")
    out.append(f"Start:     {iso_utc(info.start_ns) or '-'}")
    out.append(f"End:       {iso_utc(info.end_ns) or '-'}")
    out.append(f"Duration:  {info.duration_s:.3f} s")
    msg = f"Messages:  {info.message_count} on {len(info.channels)} channel{'s' if len(info.channels) != 1 else ''}"
    if info.attachment_channels:
        n = sum(c.count for c in info.attachment_channels)
        k = len(info.attachment_channels)
        msg += f" (+ {n} per-message attachments on {k} side channel{'s' if k != 1 else ''})"
    out.append(msg)

    if info.channels:
        out.append("")
        out.append("Channels")
        rows = []
        for c in info.channels:
            rate = c.rate_hz
            schema = c.schema_name or ("(no schema)" if not c.payload else f"(no schema, {c.payload})")
            rows.append([c.topic, schema, c.message_encoding, str(c.count),
                         "-" if rate is None else f"{rate:.2f}", _rel(c.first_ns, info.start_ns),
                         _rel(c.last_ns, info.start_ns)])
        out += _table(["topic", "schema", "encoding", "count", "rate Hz", "first", "last"], rows, right={3, 4, 5, 6})
    if info.attachment_channels:
        out.append("")
        out.append("Attachment side channels (per-message attachments that differ from the channel default)")
        rows = [[c.topic, str(c.count)] for c in info.attachment_channels]
        out += _table(["topic", "count"], rows, right={1})

    if info.session:
        out.append("")
        out.append(f"Session ({SESSION_METADATA})")
        splits = [m.data.get("split_index") for m in info.metadata if m.name == SESSION_METADATA]
        rows = [[k, _short(v)] for k, v in info.session.items() if not (k == "split_index" and len(splits) > 1)]
        out += _table(["field", "value"], rows)
        if len(splits) > 1:
            out.append(f"  split files: {len(splits)} (split_index {', '.join(str(s) for s in splits)})")

    if info.drops is not None:
        d, s = info.drops, info.stats
        out.append("")
        out.append(f"Stats ({STATS_METADATA})")
        parts = [f"{k} {s[k]}" for k in ("received_total", "written_total") if k in s]
        if d.total:
            reasons = ", ".join(f"{k} {v}" for k, v in d.by_reason.items() if v)
            parts.append(f"!! DROPPED {d.total}" + (f" ({reasons})" if reasons else ""))
        else:
            parts.append("dropped 0")
        if d.decode_errors:
            parts.append(f"!! decode errors {d.decode_errors}")
        if "error" in s:
            parts.append(f"!! recorder error: {_short(str(s['error']), 80)}")
        out.append("  " + ", ".join(parts))
        if d.by_key:
            out.append("  drops per key:")
            out += _table(["key", "dropped", "received"],
                          [[k, str(v), str(s.get(f"received.{k}", "-"))]
                           for k, v in sorted(d.by_key.items(), key=lambda kv: -kv[1])],
                          right={1, 2})
        out += _gaps_and_clocks(s)

    others = [m for m in info.metadata if m.name not in (SESSION_METADATA, STATS_METADATA)]
    if others:
        out.append("")
        out.append("Other metadata")
        for m in others:
            fields = ", ".join(f"{k}={_short(v, 40)}" for k, v in m.data.items())
            out.append(f"  {m.name} [{m.file}]: {_short(fields, 110)}")

    if info.attachments:
        out.append("")
        out.append("Attachments")
        rows = [[a.name, a.media_type, _size(a.size), a.file] for a in info.attachments]
        out += _table(["name", "media type", "size", "file"], rows, right={2})

    if info.notes:
        out.append("")
        out.append("Notes")
        out += [f"  - {n}" for n in info.notes]
    return "\n".join(out) + "\n"


def _gaps_and_clocks(s: dict) -> list[str]:
    """Samples lost before the recorder (publisher sequence gaps) and the sources' clock offsets."""
    out: list[str] = []
    gaps = s.get("sequence_gaps_total")
    if isinstance(gaps, int):
        per_key = sorted(((k.split(".", 1)[1], v) for k, v in s.items()
                          if k.startswith("sequence_gap.") and isinstance(v, int) and v), key=lambda kv: -kv[1])
        out.append(f"  {'!! ' if gaps else ''}sequence gaps (samples lost before the recorder): {gaps}"
                   + (", by key: " + ", ".join(f"{k} {v}" for k, v in per_key) if per_key else ""))
    try:
        offsets = json.loads(s["clock_offsets"]) if isinstance(s.get("clock_offsets"), str) else {}
    except ValueError:
        offsets = {}
    if offsets:
        out.append("  clock offsets (recorder log_time - source HLC stamp, median; includes transport latency):")
        rows = [[src, f"{o['median_ns'] / 1e6:.3f}", f"{o['p05_ns'] / 1e6:.3f}..{o['p95_ns'] / 1e6:.3f}",
                 str(o["samples"]), _short(", ".join(o.get("keys", [])), 60)]
                for src, o in sorted(offsets.items()) if isinstance(o, dict) and "median_ns" in o]
        out += _table(["source", "ms", "p05..p95 ms", "samples", "keys"], rows, right={1, 2, 3})
    return out


def info_as_dict(info: RecordingInfo) -> dict:
    """A JSON-serializable dict of everything in :class:`RecordingInfo`."""

    def chan(c: ChannelInfo) -> dict:
        return {
            "topic": c.topic,
            "schema_name": c.schema_name,
            "schema_encoding": c.schema_encoding,
            "message_encoding": c.message_encoding,
            "count": c.count,
            "rate_hz": c.rate_hz,
            "first_ns": c.first_ns,
            "last_ns": c.last_ns,
            "first": iso_utc(c.first_ns),
            "last": iso_utc(c.last_ns),
            "metadata": dict(c.metadata),
        }

    return {
        "finalized": info.finalized,
        "files": [
            {
                "path": str(f.path),
                "size": f.size,
                "finalized": f.finalized,
                "indexed": f.indexed,
                "messages": f.messages,
                "chunks": f.chunks,
                "chunks_bad": f.chunks_bad,
                "compression": f.compression,
                "start_ns": f.start_ns,
                "end_ns": f.end_ns,
                "profile": f.profile,
                "library": f.library,
                "unreadable_bytes": f.unreadable_bytes,
                "stop_reason": f.stop_reason,
                "notes": list(f.notes),
            }
            for f in info.files
        ],
        "size": info.size,
        "start_ns": info.start_ns,
        "end_ns": info.end_ns,
        "start": iso_utc(info.start_ns),
        "end": iso_utc(info.end_ns),
        "duration_s": info.duration_s,
        "message_count": info.message_count,
        "channels": [chan(c) for c in info.channels],
        "attachment_channels": [chan(c) for c in info.attachment_channels],
        "session": dict(info.session),
        "stats": dict(info.stats),
        "drops": None if info.drops is None else {
            "total": info.drops.total,
            "by_reason": dict(info.drops.by_reason),
            "by_key": dict(info.drops.by_key),
            "decode_errors": info.drops.decode_errors,
        },
        "metadata": [{"name": m.name, "file": m.file, "data": dict(m.data)} for m in info.metadata],
        "attachments": [
            {"name": a.name, "media_type": a.media_type, "size": a.size, "log_time_ns": a.log_time_ns,
             "create_time_ns": a.create_time_ns, "file": a.file}
            for a in info.attachments
        ],
        "notes": list(info.notes),
    }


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
