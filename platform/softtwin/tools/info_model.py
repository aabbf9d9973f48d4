"""The data model of ``softtwin info``: what ``inspect_recording`` returns.

Plain dataclasses shared by the readers that fill them, the terminal and JSON renderers
that print them, and callers that use the result directly (tests, the replayer).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from .mcap_files import ATTACHMENT_TOPIC_PREFIX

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
