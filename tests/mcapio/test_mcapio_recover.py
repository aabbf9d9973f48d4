"""softtwin recover: truncated, corrupt, complete and garbage files."""

from __future__ import annotations

import argparse
import json
import os
import random
import struct

import pytest
from mcapio_gen import cut, read_all, truth, write_recording

from softtwin.cli.info import format_info, info_as_dict
from softtwin.cli.recover import add_arguments, run
from softtwin.mcapio.inspection import inspect_recording
from softtwin.mcapio.records import OutputExistsError, RecordingError
from softtwin.mcapio.recover import PLACEHOLDER_TOPIC_PREFIX, RECOVERY_METADATA, default_destination, recover


def expected_at(t, n: int):
    """What a recovery of the first n bytes must hold: messages of complete chunks etc."""
    chunks = [c for c in t.chunks if c.end <= n]
    msgs = [(t.channels[m.channel_id].topic, m.channel_id, m.log_time, m.publish_time, m.sequence, m.data)
            for c in chunks for m in c.messages]
    channel_ids = {ch.id for c in chunks for ch in c.channels}
    metadata = [(name, data) for (_, end, name, data) in t.metadata if end <= n]
    atts = [(name, data) for (_, end, name, data) in t.attachments if end <= n]
    return chunks, msgs, channel_ids, metadata, atts


def check_recovered(t, out, n: int, report):
    chunks, msgs, channel_ids, metadata, atts = expected_at(t, n)
    summary, got, got_md, got_atts = read_all(out)
    assert got == msgs
    assert report.messages == len(msgs)
    assert report.chunks_ok == len(chunks)
    assert report.chunks_bad == 0
    # channels: same ids, topics, encodings, schemas and metadata as the source
    assert set(summary.channels) == channel_ids
    for cid, ch in summary.channels.items():
        src = t.channels[cid]
        assert (ch.topic, ch.message_encoding, ch.schema_id, ch.metadata) == (
            src.topic, src.message_encoding, src.schema_id, src.metadata)
        if ch.schema_id:
            s, s0 = summary.schemas[ch.schema_id], t.schemas[ch.schema_id]
            assert (s.name, s.encoding, s.data) == (s0.name, s0.encoding, s0.data)
    # metadata and attachments that were complete, plus the recovery record last
    assert got_md[:-1] == metadata
    assert got_md[-1][0] == RECOVERY_METADATA
    rec = got_md[-1][1]
    assert rec["messages"] == str(len(msgs))
    assert int(rec["unread_bytes"]) == report.bytes_total - report.bytes_read
    assert rec["stop_reason"] == report.stop_reason
    assert [(a[0], a[2]) for a in got_atts] == atts
    # statistics agree with the content
    st = summary.statistics
    assert st.message_count == len(msgs)
    assert st.chunk_count == len(summary.chunk_indexes) == len(chunks)
    if msgs:
        assert st.message_start_time == min(m[2] for m in msgs)
        assert st.message_end_time == max(m[2] for m in msgs)


@pytest.fixture(params=["zstd", "lz4", "none"])
def source(request, tmp_path):
    src = tmp_path / "src.mcap"
    write_recording(src, compression=request.param, n=40, stats={"received_total": "10"})
    return src


def test_cut_at_every_record_boundary(source, tmp_path):
    t = truth(source)
    assert len(t.chunks) > 5
    cuts = sorted({b + d for b in t.boundaries for d in (-1, 0, 1) if 9 <= b + d <= t.size})
    header_end = t.boundaries[1]
    for n in cuts:
        part = cut(source, tmp_path / f"cut{n}.mcap.active", n)
        if n < header_end:  # no complete header record: nothing to recover
            with pytest.raises(RecordingError):
                recover(part)
            continue
        report = recover(part)
        assert report.dst == tmp_path / f"cut{n}.mcap"
        assert report.bytes_total == n
        check_recovered(t, report.dst, n, report)
        os.unlink(part)
        os.unlink(report.dst)


def test_cut_at_random_offsets(tmp_path):
    rng = random.Random(1234)
    for compression in ("zstd", "lz4", "none"):
        src = tmp_path / f"big-{compression}.mcap"
        write_recording(src, compression=compression, n=300, chunk_size=1500)
        t = truth(src)
        for k in range(60):
            n = rng.randrange(t.boundaries[1], t.size + 1)
            part = cut(src, tmp_path / "part.mcap", n)
            report = recover(part, tmp_path / f"out-{compression}-{k}.mcap")
            check_recovered(t, report.dst, n, report)
            assert report.bytes_read <= n


def test_complete_file_is_copied_faithfully(source):
    t = truth(source)
    report = recover(source)
    assert report.dst == source.with_name("src.recovered.mcap")
    assert report.source_complete and report.bytes_read == report.bytes_total
    check_recovered(t, report.dst, t.size, report)
    # same chunks, same compression, byte for byte
    with open(report.dst, "rb") as f:
        from mcap.reader import make_reader
        out_chunks = make_reader(f).get_summary().chunk_indexes
    src_bytes, out_bytes = source.read_bytes(), report.dst.read_bytes()
    assert [c.compression for c in out_chunks] == [
        c.compression for c in make_reader(open(source, "rb")).get_summary().chunk_indexes]
    for a, b in zip(t.chunks, out_chunks):
        assert src_bytes[a.start:a.end] == out_bytes[b.chunk_start_offset:b.chunk_start_offset + b.chunk_length]
    # recovering the copy again gives the same messages
    again = recover(report.dst)
    assert read_all(again.dst)[1] == read_all(report.dst)[1]


def test_unfinished_writer_file(tmp_path):
    """What a killed recorder leaves: flushed chunks, no DataEnd, no summary."""
    active = tmp_path / "session.mcap.active"
    spec = write_recording(active, finish=False, n=50)
    report = recover(active)
    assert report.dst == tmp_path / "session.mcap"
    assert "without a footer" in report.stop_reason
    assert report.bytes_read == report.bytes_total
    _, msgs, md, atts = read_all(report.dst)
    assert sorted(m[2] for m in msgs) == sorted(t for ts in spec.times.values() for t in ts)
    assert [n for n, _ in md] == ["softtwin.session", "softtwin.note", RECOVERY_METADATA]
    assert atts[0][0] == "rig.yaml"


def flip(path, offset, count=8):
    data = bytearray(path.read_bytes())
    for i in range(count):
        data[offset + i] ^= 0xA5
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
@pytest.mark.parametrize("truncate", [False, True])
def test_corrupt_chunk_in_the_middle(tmp_path, compression, truncate):
    src = tmp_path / "src.mcap"
    write_recording(src, compression=compression, n=60, late_channel=False)
    t = truth(src)
    k = len(t.chunks) // 2
    bad = t.chunks[k]
    flip(src, bad.data_offset + bad.data_length // 2)
    n = t.chunks[-2].end if truncate else t.size
    if truncate:
        cut(src, src, n)
    report = recover(src, tmp_path / "out.mcap")
    assert report.chunks_bad == 1
    assert len(report.problems) == 1 and str(bad.start) in report.problems[0]
    good = [c for i, c in enumerate(t.chunks) if i != k and c.end <= n]
    assert report.chunks_ok == len(good)
    _, msgs, _, _ = read_all(report.dst)
    assert [(m[2], m[5]) for m in msgs] == [(m.log_time, m.data) for c in good for m in c.messages]
    assert report.messages == len(msgs)


@pytest.mark.parametrize("truncate", [False, True])
def test_corrupt_first_chunk_loses_channel_definitions(tmp_path, truncate):
    """The channels are defined in chunk 0; corrupting it must not lose later messages."""
    src = tmp_path / "src.mcap"
    write_recording(src, n=60, late_channel=False)
    t = truth(src)
    assert t.chunks[0].channels
    flip(src, t.chunks[0].data_offset + 2)
    if truncate:
        cut(src, src, t.chunks[-1].end + 3)
    report = recover(src, tmp_path / "out.mcap")
    assert report.chunks_bad == 1
    summary, msgs, _, _ = read_all(report.dst)
    good = t.chunks[1:]
    assert [(m[2], m[5]) for m in msgs] == [(m.log_time, m.data) for c in good for m in c.messages]
    topics = {m[0] for m in msgs}
    if truncate:  # no summary in the source: placeholders keep the messages
        assert report.placeholders >= 1
        assert all(tp.startswith(PLACEHOLDER_TOPIC_PREFIX) for tp in topics)
        for ch in summary.channels.values():
            assert ch.metadata["softtwin.payload"] == "unknown"
    else:  # the source's summary still has the definitions
        assert report.placeholders == 0 and report.restored_from_summary >= 1
        assert topics <= {c.topic for c in t.channels.values()}
        for cid, ch in summary.channels.items():
            assert ch.metadata == t.channels[cid].metadata


def test_corrupt_chunk_length_stops_cleanly(tmp_path):
    src = tmp_path / "src.mcap"
    write_recording(src, n=60)
    t = truth(src)
    k = len(t.chunks) // 2
    data = bytearray(src.read_bytes())
    struct.pack_into("<Q", data, t.chunks[k].start + 1, 1 << 40)
    src.write_bytes(bytes(data))
    report = recover(src, tmp_path / "out.mcap")
    assert report.bytes_read == t.chunks[k].start
    assert "truncated Chunk record" in report.stop_reason
    check_recovered(t, report.dst, t.chunks[k].start, report)


def test_corrupt_opcode_stops_cleanly(tmp_path):
    src = tmp_path / "src.mcap"
    write_recording(src, n=60)
    t = truth(src)
    k = len(t.chunks) // 2
    data = bytearray(src.read_bytes())
    data[t.chunks[k].start] = 0x00
    src.write_bytes(bytes(data))
    report = recover(src, tmp_path / "out.mcap")
    assert "invalid record opcode 0x00" in report.stop_reason
    check_recovered(t, report.dst, t.chunks[k].start, report)


def test_corrupt_attachment_is_skipped(tmp_path):
    src = tmp_path / "src.mcap"
    write_recording(src, n=30)
    t = truth(src)
    off, end, name, _ = t.attachments[0]
    flip(src, end - 40, 4)  # inside the attachment data: CRC mismatch
    report = recover(src, tmp_path / "out.mcap")
    assert report.records_skipped == 1 and "CRC" in report.problems[0]
    _, msgs, md, atts = read_all(report.dst)
    assert atts == []
    assert len(msgs) == sum(len(c.messages) for c in t.chunks)


# ----------------------------------------------------------------------- garbage


@pytest.mark.parametrize(
    "content, words",
    [
        (b"", "empty"),
        (bytes(random.Random(7).randrange(256) for _ in range(5000)), "not an MCAP file"),
        (b"hello, this is a text file\nnot a recording\n", "text"),
        (b"\x89MCAP0\r\n", "only the MCAP magic"),
        (b"\x89MCA", "shorter than the MCAP magic"),
        (b"\x89MCAP1\r\n" + b"\x00" * 100, "version"),
        (b"\x89MCAP0\r\n\x01\xff\x00\x00", "nothing to recover"),
        (b"\x89MCAP0\r\n" + b"\x05" + struct.pack("<Q", 30) + b"\x00" * 30, "not a Header"),
    ],
)
def test_garbage_raises_recording_error(tmp_path, content, words):
    p = tmp_path / "bad.mcap"
    p.write_bytes(content)
    with pytest.raises(RecordingError) as e:
        recover(p)
    assert words in str(e.value)
    assert str(p) in str(e.value)
    assert sorted(os.listdir(tmp_path)) == ["bad.mcap"]  # no output, no temp file


def test_missing_file(tmp_path):
    with pytest.raises(RecordingError, match="no such file"):
        recover(tmp_path / "nope.mcap")


def test_refuses_to_overwrite(tmp_path):
    active = tmp_path / "x.mcap.active"
    write_recording(active, finish=False, n=20)
    existing = tmp_path / "x.mcap"
    existing.write_bytes(b"precious")
    with pytest.raises(OutputExistsError, match="already exists"):
        recover(active)
    with pytest.raises(FileExistsError):
        recover(active, existing)
    assert existing.read_bytes() == b"precious"
    with pytest.raises(RecordingError, match="source file itself"):
        recover(active, active)
    other = recover(active, tmp_path / "y.mcap")
    assert other.messages > 0
    assert sorted(os.listdir(tmp_path)) == ["x.mcap", "x.mcap.active", "y.mcap"]


def test_default_destination_rule(tmp_path):
    assert default_destination(tmp_path / "a.mcap.active") == tmp_path / "a.mcap"
    assert default_destination(tmp_path / "a.mcap") == tmp_path / "a.recovered.mcap"
    assert default_destination(tmp_path / "a-0003.mcap") == tmp_path / "a-0003.recovered.mcap"
    assert default_destination(tmp_path / "dump.bin") == tmp_path / "dump.bin.recovered.mcap"


def test_progress_bar_without_tty(tmp_path, capsys):
    src = tmp_path / "x.mcap.active"
    write_recording(src, n=100)
    report = recover(src, progress=True)
    assert report.messages > 0
    captured = capsys.readouterr()
    assert captured.out == ""


# ----------------------------------------------------------------------- CLI


def parse(*argv):
    p = argparse.ArgumentParser(prog="softtwin recover")
    add_arguments(p)
    return p.parse_args(list(argv))


def test_cli_ok_and_errors(tmp_path, capsys):
    src = tmp_path / "x.mcap.active"
    write_recording(src, n=30, finish=False)
    assert run(parse(str(src))) == 0
    out = capsys.readouterr().out
    assert "x.mcap" in out and "messages" in out
    # second time: the output exists -> one clear line, exit 2
    assert run(parse(str(src))) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "already exists" in err and "Traceback" not in err
    bad = tmp_path / "bad.mcap"
    bad.write_text("not mcap")
    assert run(parse(str(bad), "-o", str(tmp_path / "o.mcap"))) == 2
    err = capsys.readouterr().err
    assert err.startswith("softtwin recover: error:") and err.count("\n") == 1
    assert run(parse(str(src), str(bad), "-o", str(tmp_path / "o.mcap"))) == 2
    assert run(parse(str(src), "-q", "-o", str(tmp_path / "q.mcap"))) == 0
    assert capsys.readouterr().out == ""
    assert (tmp_path / "q.mcap").exists()


def test_unchunked_source(tmp_path):
    """Messages outside chunks are kept, gathered into indexed chunks."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    src = tmp_path / "flat.mcap"
    with open(src, "wb") as f:
        w = Writer(f, use_chunking=False)
        w.start()
        s = w.register_schema("std_msgs/msg/String", "ros2msg", b"string data")
        a = w.register_channel("softtwin/f1/a", "cdr", s, {"softtwin.payload": "ros2-cdr"})
        b = w.register_channel("softtwin/f1/b", "application/json", 0, {"softtwin.payload": "json"})
        w.add_metadata("softtwin.session", {"session_id": "x"})
        for i in range(40):
            w.add_message(a if i % 2 else b, 1000 + i, f"{i}".encode() * (i % 5 + 1), 999 + i, sequence=i)
        w.finish()
    data = src.read_bytes()
    ends, pos = [], 8
    while pos < len(data) - 8:
        op, ln = struct.unpack_from("<BQ", data, pos)
        pos += 9 + ln
        ends.append((op, pos))
    with open(src, "rb") as f:
        all_msgs = [(c.topic, m.log_time, m.data) for _, c, m in make_reader(f).iter_messages(log_time_order=False)]
    for n in sorted({e for _, e in ends} | {e - 3 for _, e in ends}):
        if n < ends[0][1]:
            continue
        part = cut(src, tmp_path / "part.mcap", n)
        report = recover(part, tmp_path / f"out{n}.mcap")
        k = sum(1 for op, e in ends if op == 0x05 and e <= n)
        summary, msgs, md, _ = read_all(report.dst)
        assert [(m[0], m[2], m[5]) for m in msgs] == all_msgs[:k]
        if k:
            assert summary.chunk_indexes and all(c.compression == "" for c in summary.chunk_indexes)
            assert summary.channels[1].metadata == {"softtwin.payload": "ros2-cdr"}


@pytest.mark.parametrize("compression", ["zstd", "none"])
def test_random_damage_never_breaks_recover(tmp_path, compression):
    """Flipped bytes anywhere plus a random cut: a RecordingError or a file every reader opens."""
    src = tmp_path / "src.mcap"
    write_recording(src, compression=compression, n=50, stats={"dropped_total": "0"})
    clean = src.read_bytes()
    rng = random.Random(99 if compression == "zstd" else 98)
    outcomes = {"ok": 0, "error": 0}
    for k in range(150):
        data = bytearray(clean)
        for _ in range(rng.randint(1, 4)):
            data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
        data = data[: rng.randrange(len(data) // 2, len(data) + 1)]
        p = tmp_path / "damaged.mcap"
        p.write_bytes(bytes(data))
        try:  # info copes too
            info = inspect_recording(p)
            format_info(info)
            json.dumps(info_as_dict(info))
        except RecordingError:
            pass
        try:
            report = recover(p, tmp_path / f"out{k}.mcap")
        except RecordingError as e:
            assert str(p) in str(e)
            outcomes["error"] += 1
            continue
        summary, msgs, md, _ = read_all(report.dst)
        assert report.messages == len(msgs) == summary.statistics.message_count
        assert md[-1][0] == RECOVERY_METADATA
        outcomes["ok"] += 1
    assert outcomes["ok"] > 100


def test_chunk_that_readers_reject_is_reencoded(tmp_path):
    """A zstd chunk split in two frames: intact content (CRC ok) that the ordinary readers
    cannot decompress; recover keeps its messages and re-encodes it."""
    import zstandard

    src = tmp_path / "src.mcap"
    write_recording(src, n=40, late_channel=False)
    t = truth(src)
    k = 3
    c = t.chunks[k]
    data = src.read_bytes()
    body = data[c.start + 9 : c.end]
    plain = zstandard.decompress(data[c.data_offset : c.data_offset + c.data_length])
    two = zstandard.compress(plain[:100]) + zstandard.compress(plain[100:])
    head = body[: c.data_offset - c.start - 9 - 8]
    new_body = head + struct.pack("<Q", len(two)) + two
    new = data[: c.start] + struct.pack("<BQ", 0x06, len(new_body)) + new_body + data[c.end : t.chunks[-1].end]
    active = tmp_path / "odd.mcap.active"
    active.write_bytes(new)
    report = recover(active)
    assert report.chunks_reencoded == 1 and report.chunks_bad == 0
    _, msgs, _, _ = read_all(report.dst)  # the ordinary reader, with CRC checks
    assert [(m[2], m[5]) for m in msgs] == [(m.log_time, m.data) for ch in t.chunks for m in ch.messages]
