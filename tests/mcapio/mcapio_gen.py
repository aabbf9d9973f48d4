"""Generate softtwin-style MCAP recordings for the tool tests, and read back ground truth.

Imported by the tests of this folder (``from mcapio_gen import ...``); the unusual
module name keeps it from clashing with helpers of other test folders.
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass, field
from pathlib import Path

from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Channel, Message
from mcap.stream_reader import breakup_chunk
from mcap.writer import CompressionType, Writer

from softtwin.mcapio.records import parse_chunk

BASE_NS = 1_700_000_000_000_000_000  # 2023-11-14T22:13:20Z
STRING_SCHEMA = b"string data\n"
POSE_SCHEMA = b"float64 x\nfloat64 y\nfloat64 z\n"

COMPRESSIONS = {
    "none": CompressionType.NONE,
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
}


@dataclass
class Spec:
    """What a generated file holds (per channel: topic -> list of log times)."""

    path: Path
    times: dict[str, list[int]] = field(default_factory=dict)
    metadata: list[tuple[str, dict[str, str]]] = field(default_factory=list)
    attachments: list[tuple[str, str, bytes]] = field(default_factory=list)


def payload(topic: str, i: int) -> bytes:
    return f"{topic}#{i}:".encode() + bytes((i * 7 + k) % 256 for k in range(i % 23))


def write_recording(
    path: Path,
    *,
    compression: str = "zstd",
    chunk_size: int = 400,
    n: int = 60,
    start_ns: int = BASE_NS,
    period_ns: int = 10_000_000,
    split_index: int = 0,
    session_id: str = "sess-1",
    stats: dict[str, str] | None = None,
    finish: bool = True,
    late_channel: bool = True,
) -> Spec:
    """A small softtwin-like recording.

    Channels: ``softtwin/f1/armature`` (ros2msg schema, cdr, every step), ``softtwin/f1/raw``
    (no schema, unknown payload, every 3rd step), ``softtwin.attachment/softtwin/f1/armature``
    (companion attachment channel, every 10th step) and, with ``late_channel``, a channel
    registered half way (``softtwin/f1/markers``) so its definition sits in a later chunk.
    Metadata ``softtwin.session`` at the start, an attachment, a mid-file metadata record,
    and ``softtwin.stats`` at the end (when ``finish``).
    """
    spec = Spec(path)
    f = open(path, "wb")
    w = Writer(f, chunk_size=chunk_size, compression=COMPRESSIONS[compression])
    w.start(profile="ros2", library="softtwin-test")
    s_pose = w.register_schema("softtwin_msgs/msg/ArmaturePose", "ros2msg", POSE_SCHEMA)
    arm = w.register_channel(
        "softtwin/f1/armature", "cdr", s_pose,
        {"zenoh.encoding": "application/cdr;softtwin_msgs/msg/ArmaturePose", "softtwin.payload": "ros2-cdr",
         "softtwin.attachment": "seq:u64"},
    )
    raw = w.register_channel(
        "softtwin/f1/raw", "application/octet-stream", 0,
        {"zenoh.encoding": "application/octet-stream", "softtwin.payload": "unknown"},
    )
    side = w.register_channel(
        "softtwin.attachment/softtwin/f1/armature", "application/octet-stream", 0,
        {"softtwin.payload": "unknown"},
    )
    session = {"session_id": session_id, "split_index": str(split_index), "host": "testhost",
               "versions": json.dumps({"softtwin": "0.1.0", "mcap": "1.6.0"}), "clock": "realtime"}
    w.add_metadata("softtwin.session", session)
    spec.metadata.append(("softtwin.session", session))
    att = b"rig: {bones: 8}\n" * 20
    w.add_attachment(start_ns, start_ns, "rig.yaml", "application/yaml", att)
    spec.attachments.append(("rig.yaml", "application/yaml", att))

    ids = {"softtwin/f1/armature": arm, "softtwin/f1/raw": raw, "softtwin.attachment/softtwin/f1/armature": side}
    for topic in ids:
        spec.times[topic] = []
    for i in range(n):
        t = start_ns + i * period_ns
        if late_channel and i == n // 2:
            s_str = w.register_schema("std_msgs/msg/String", "ros2msg", STRING_SCHEMA)
            ids["softtwin/f1/markers"] = w.register_channel(
                "softtwin/f1/markers", "cdr", s_str, {"softtwin.payload": "ros2-cdr"})
            spec.times["softtwin/f1/markers"] = []
            md = {"event": "markers appeared", "step": str(i)}
            w.add_metadata("softtwin.note", md)
            spec.metadata.append(("softtwin.note", md))
        todo = ["softtwin/f1/armature"]
        if i % 3 == 0:
            todo.append("softtwin/f1/raw")
        if i % 10 == 0:
            todo.append("softtwin.attachment/softtwin/f1/armature")
        if "softtwin/f1/markers" in ids and i % 2 == 0:
            todo.append("softtwin/f1/markers")
        for k, topic in enumerate(todo):
            tt = t + k * 1000
            w.add_message(ids[topic], tt, payload(topic, i), tt - 500, sequence=i)
            spec.times[topic].append(tt)
    if finish:
        if stats is not None:
            w.add_metadata("softtwin.stats", stats)
            spec.metadata.append(("softtwin.stats", stats))
        w.finish()
    else:
        w.flush()
    f.close()
    return spec


# ----------------------------------------------------------------------- ground truth


@dataclass
class ChunkTruth:
    start: int
    end: int  # offset just after the chunk record
    data_offset: int  # offset of the compressed data in the file
    data_length: int
    channels: list[Channel]
    messages: list[Message]


@dataclass
class Truth:
    size: int
    channels: dict[int, Channel]
    schemas: dict
    chunks: list[ChunkTruth]
    metadata: list[tuple[int, int, str, dict]]  # (offset, end, name, data)
    attachments: list[tuple[int, int, str, bytes]]
    boundaries: list[int]


def truth(path: Path) -> Truth:
    """Ground truth of a finalized file, from the ordinary mcap reader and a plain record walk."""
    data = path.read_bytes()
    with open(path, "rb") as f:
        r = make_reader(f)
        summary = r.get_summary()
        metadata = []
        for mi in summary.metadata_indexes:
            metadata.append((mi.offset, mi.offset + mi.length, mi.name, None))
        mds = list(r.iter_metadata())
        metadata = [(o, e, n, dict(m.metadata)) for (o, e, n, _), m in zip(metadata, mds)]
        atts = list(r.iter_attachments())
        attachments = [(ai.offset, ai.offset + ai.length, ai.name, a.data)
                       for ai, a in zip(summary.attachment_indexes, atts)]
    chunks = []
    for ci in summary.chunk_indexes:
        start = ci.chunk_start_offset
        body = data[start + 9 : start + ci.chunk_length]
        chunk = parse_chunk(body)
        recs = breakup_chunk(chunk, validate_crc=True)
        clen = struct.unpack_from("<I", body, 28)[0]
        doff = start + 9 + 32 + clen + 8
        chunks.append(ChunkTruth(start, start + ci.chunk_length, doff, len(chunk.data),
                                 [x for x in recs if isinstance(x, Channel)],
                                 [x for x in recs if isinstance(x, Message)]))
    boundaries = []
    pos = 8
    while pos < len(data) - 8:
        boundaries.append(pos)
        op, ln = struct.unpack_from("<BQ", data, pos)
        pos += 9 + ln
    boundaries.append(pos)
    boundaries.append(len(data))
    return Truth(len(data), dict(summary.channels), dict(summary.schemas), chunks, metadata, attachments, boundaries)


def read_all(path: Path):
    """Everything in a file, through the ordinary mcap reader (which needs the summary)."""
    with open(path, "rb") as f:
        r = make_reader(f, validate_crcs=True)
        summary = r.get_summary()
        assert summary is not None, "no summary"
        msgs = [(c.topic, m.channel_id, m.log_time, m.publish_time, m.sequence, m.data)
                for _, c, m in r.iter_messages(log_time_order=False)]
        metadata = [(m.name, dict(m.metadata)) for m in r.iter_metadata()]
        atts = [(a.name, a.media_type, a.data) for a in r.iter_attachments()]
    # a streaming reader needs every channel defined before its first message
    with open(path, "rb") as f:
        streamed = [(c.topic, m.channel_id, m.log_time, m.publish_time, m.sequence, m.data)
                    for _, c, m in NonSeekingReader(f, validate_crcs=True).iter_messages(log_time_order=False)]
    assert streamed == msgs
    return summary, msgs, metadata, atts


def cut(src: Path, dst: Path, n: int) -> Path:
    dst.write_bytes(src.read_bytes()[:n])
    return dst


def write_manifest(folder: Path, name: str, files: list[str], finished: bool = True,
                   session_id: str = "sess-1") -> Path:
    p = folder / f"{name}.session.json"
    p.write_text(json.dumps({"session_id": session_id, "name": name, "files": files, "finished": finished}))
    return p
