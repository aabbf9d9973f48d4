"""Continuing a session whose recorder died: the next split of the same session.

A recorder killed with SIGKILL leaves its open file as `.active`; start-up
recovery (leftovers.py) finalizes it, but the copy has no `softtwin.stats`
record: only a recorder that closed the file writes one. Started again with
the same output, the recorder continues that session instead of refusing the
name: same session id, next split index, every file in the manifest, and the
sequence numbers of the last recorded samples, so the samples the crash cost
show up as sequence gaps. A finished session (manifest `finished`, or a
single file with stats) is never touched.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from mcap.reader import make_reader

from softtwin.bus.attachment import SEQ_LAYOUT
from softtwin.record import layout
from softtwin.record.files import OutputError, SessionPaths, active, is_locked


@dataclass(frozen=True)
class Resume:
    """What a restarted recorder continues: the files so far and the last sequence number per key."""

    session_id: str
    files: tuple[Path, ...]
    last_seq: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.session_id or not self.files:
            raise ValueError("a resumed session needs its id and at least one file")

    @property
    def next_index(self) -> int:
        return len(self.files)


def find_unfinished(paths: SessionPaths) -> Resume | None:
    """The unfinished session written to `paths` before, None when there is none (a fresh start).

    Raises OutputError when files of the session exist that cannot be continued
    (finished, still written by another recorder, unreadable).
    """
    if paths.manifest.exists():
        return _from_manifest(paths)
    single = paths.file(0) if not paths.split else None
    if single is not None and single.exists() and not active(single).exists():
        session_id, has_stats = _session_of(single)
        if session_id is None or has_stats:
            return None  # finished, or not ours: check_free refuses it with the usual message
        return Resume(session_id, (single,), _last_seq(single))
    return None


def _from_manifest(paths: SessionPaths) -> Resume | None:
    try:
        doc = json.loads(paths.manifest.read_text())
        names = [str(n) for n in doc["files"]]
        session_id = str(doc["session_id"])
        finished = bool(doc["finished"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise OutputError(f"{paths.manifest}: cannot continue this session, "
                          f"the manifest is unreadable ({exc})") from None
    if finished:
        return None
    files = [paths.folder / n for n in names]
    for f in files:
        if active(f).exists():
            state = "another recorder is writing it" if is_locked(active(f)) else "run softtwin recover on it"
            raise OutputError(f"{active(f)} exists: {state}; the session cannot be continued yet")
    files = [f for f in files if f.exists()]
    if not files:
        return None
    return Resume(session_id, tuple(files), _last_seq(files[-1]))


def _session_of(path: Path) -> tuple[str | None, bool]:
    """(session id, whether a recorder closed it) from the file's metadata records."""
    session_id, has_stats = None, False
    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            for md in reader.iter_metadata():
                if md.name == layout.SESSION_METADATA:
                    session_id = md.metadata.get("session_id") or session_id
                elif md.name == layout.STATS_METADATA:
                    has_stats = True
    except Exception:
        return None, False  # not a recording of ours: refused as an existing file, never touched
    return session_id, has_stats


def _last_seq(path: Path) -> dict[str, int]:
    """The sequence number of the last sample of every softtwin-sequenced channel of `path`."""
    out: dict[str, int] = {}
    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            if summary is None:
                return out
            topics = [c.topic for c in summary.channels.values()
                      if c.metadata.get(layout.META_ATTACHMENT) == SEQ_LAYOUT]
            for topic in topics:
                for _, _, message in reader.iter_messages(topics=[topic], reverse=True, log_time_order=True):
                    out[topic] = message.sequence
                    break
    except Exception as exc:
        raise OutputError(f"{path}: cannot continue this session, the file does not read ({exc})") from None
    return out
