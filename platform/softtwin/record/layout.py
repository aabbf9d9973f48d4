"""How softtwin lays Zenoh samples out in MCAP: the names readers rely on.

One channel per key (topic = the key). Known CDR types get a `ros2msg`
schema with every dependency embedded, so Foxglove, Rerun and ROS 2 tooling
decode them; JSON is schemaless `json`; anything else is kept as raw bytes
with `softtwin.payload = unknown` and the Zenoh encoding as the message
encoding, never mislabelled.

Attachments: each channel has a default layout (that of its first sample).
`softtwin-seq-v1` attachments are rebuilt from the MCAP `sequence`, `none`
means no attachment. A sample whose attachment cannot be rebuilt that way
gets a companion message on `softtwin.attachment/<key>`, written just
before it with the same log_time and sequence: 1 byte (0 none, 1 present)
plus the attachment bytes.
"""

from __future__ import annotations

from dataclasses import dataclass

from softtwin.bus.attachment import SEQ_LAYOUT

COMPANION_PREFIX = "softtwin.attachment/"
COMPANION_ENCODING = "softtwin-attachment-v1"
ATTACHMENT_NONE = "none"
ATTACHMENT_RAW = "raw"

META_ENCODING = "zenoh.encoding"
META_PAYLOAD = "softtwin.payload"
META_ATTACHMENT = "softtwin.attachment"

SESSION_METADATA = "softtwin.session"
STATS_METADATA = "softtwin.stats"
REPEATS_METADATA = "softtwin.latched_repeats"

PAYLOAD_CDR = "ros2-cdr"
PAYLOAD_JSON = "json"
PAYLOAD_UNKNOWN = "unknown"

CLOCKS = ("log_time: CLOCK_REALTIME of the recorder host, taken in the Zenoh receive callback; "
          "publish_time: the source's Zenoh HLC timestamp (NTP64 as Unix ns), "
          "log_time when the source sent none")


@dataclass(frozen=True)
class ChannelSpec:
    """What a key's channel looks like in every file of a session."""

    topic: str
    message_encoding: str
    payload_kind: str
    zenoh_encoding: str
    schema_name: str | None
    schema_text: str | None
    attachment_layout: str

    def metadata(self) -> dict[str, str]:
        return {META_ENCODING: self.zenoh_encoding, META_PAYLOAD: self.payload_kind,
                META_ATTACHMENT: self.attachment_layout}


def attachment_layout_of(attachment: bytes | None, parse_seq) -> str:
    if attachment is None:
        return ATTACHMENT_NONE
    if parse_seq(attachment) is not None:
        return SEQ_LAYOUT
    return ATTACHMENT_RAW


def resolve_channel(key: str, zenoh_encoding: str, attachment_layout: str, registry) -> ChannelSpec:
    """The channel for the first sample seen on `key`; unknown types are marked, not guessed."""
    type_name = registry.type_from_encoding(zenoh_encoding)
    if type_name is not None:
        return ChannelSpec(key, "cdr", PAYLOAD_CDR, zenoh_encoding, type_name,
                           registry.schema_text(type_name), attachment_layout)
    base = zenoh_encoding.split(";", 1)[0]
    if base in ("application/json", "text/json"):
        return ChannelSpec(key, "json", PAYLOAD_JSON, zenoh_encoding, None, None, attachment_layout)
    return ChannelSpec(key, zenoh_encoding or "zenoh/bytes", PAYLOAD_UNKNOWN, zenoh_encoding, None, None,
                       attachment_layout)


def companion_topic(key: str) -> str:
    return COMPANION_PREFIX + key


def encode_companion(attachment: bytes | None) -> bytes:
    return b"\x00" if attachment is None else b"\x01" + attachment


def decode_companion(data: bytes) -> bytes | None:
    if not data or data[0] not in (0, 1):
        raise ValueError("corrupt attachment companion record")
    return None if data[0] == 0 else bytes(data[1:])
