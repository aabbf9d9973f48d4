"""What ``softtwin recover`` did: the report returned to callers and its metadata record.

The same counters are printed as the summary line and written into the recovered file
(``softtwin.recovery``), so they are defined once here.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

RECOVERY_METADATA = "softtwin.recovery"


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
