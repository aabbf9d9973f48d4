"""SessionWriter and Timeline without Zenoh: the file layout, splits, latched state, faithful read-back."""

from __future__ import annotations

import json
import shutil

import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from softtwin.bus.attachment import seq_attachment
from softtwin.record import layout
from softtwin.record.files import OutputError
from softtwin.record.writer import Received, SessionWriter, TypeChangedError, WriterConfig
from softtwin.replay.timeline import Timeline

T0 = 1_700_000_000_000_000_000


def frame(registry, i: int) -> bytes:
    return registry.encode("softtwin_msgs/msg/SensorFrame", {
        "header": {"stamp": {"sec": 1_700_000_000 + i, "nanosec": i}, "frame_id": "f1"},
        "source": "sim", "sample_index": i, "channel_names": ["s0.r", "s0.g"], "units": ["count", "count"],
        "values": [float(i), float(2 * i)]})


def sensor_sample(registry, i, attachment="seq"):
    att = seq_attachment(i) if attachment == "seq" else attachment
    return Received(T0 + i * 1_000_000, "softtwin/f1/sensors/raw", frame(registry, i),
                    registry.zenoh_encoding("softtwin_msgs/msg/SensorFrame"), att, T0 + i * 1_000_000 - 500)


def make_writer(tmp_path, registry, **kw):
    cfg = WriterConfig(output=tmp_path / "s.mcap", chunk_size_bytes=4096, **kw)
    return SessionWriter(cfg, registry, "sid", {"host": "test"}, [("rig.json", "application/json", b"{}")],
                         latched=lambda key: key.endswith("/mesh/topology"))


def test_file_is_active_then_final_and_decodes(tmp_path, registry):
    w = make_writer(tmp_path, registry)
    for i in range(50):
        w.write(sensor_sample(registry, i))
    assert (tmp_path / "s.mcap.active").exists() and not (tmp_path / "s.mcap").exists()
    files = w.finish({"received_total": "50"})
    assert files == [tmp_path / "s.mcap"] and not (tmp_path / "s.mcap.active").exists()
    with open(files[0], "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert [s.name for s in summary.schemas.values()] == ["softtwin_msgs/msg/SensorFrame"]
        (ch,) = summary.channels.values()
        assert ch.topic == "softtwin/f1/sensors/raw" and ch.message_encoding == "cdr"
        assert ch.metadata[layout.META_ATTACHMENT] == "softtwin-seq-v1"
        decoded = list(reader.iter_decoded_messages())
        assert [m.sequence for _, _, m, _ in decoded] == list(range(50))
        assert [d.sample_index for _, _, _, d in decoded] == list(range(50))
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert meta[layout.SESSION_METADATA]["host"] == "test"
        assert meta[layout.STATS_METADATA]["messages_in_file"] == "50"
        assert [a.name for a in reader.iter_attachments()] == ["rig.json"]


def test_every_sample_comes_back_bit_identical(tmp_path, registry):
    w = make_writer(tmp_path, registry)
    sent = []
    for i in range(30):
        kind = i % 5
        if kind == 0:
            rec = sensor_sample(registry, i)
        elif kind == 1:
            rec = sensor_sample(registry, i, attachment=None)
        elif kind == 2:
            rec = sensor_sample(registry, i, attachment=b"foreign-" + bytes([i]))
        elif kind == 3:
            rec = Received(T0 + i * 1_000_000, "softtwin/f1/notes", json.dumps({"i": i}).encode(),
                           "application/json", None, T0)
        else:
            rec = Received(T0 + i * 1_000_000, "other/raw", bytes([i]) * 7, "zenoh/bytes", b"x" * i, T0)
        w.write(rec)
        sent.append(rec)
    w.finish({})
    timeline = Timeline([tmp_path / "s.mcap"])
    got = list(timeline.samples())
    timeline.close()
    assert [(s.key, s.payload, s.encoding, s.attachment, s.log_time_ns, s.publish_time_ns) for s in got] == \
        [(r.key, r.payload, r.encoding, r.attachment, r.log_time_ns, r.publish_time_ns) for r in sent]


def test_unknown_payload_is_marked_not_mislabelled(tmp_path, registry):
    w = make_writer(tmp_path, registry)
    w.write(Received(T0, "softtwin/f1/x", b"\x01\x02", "application/cdr;nobody_msgs/msg/Nothing", None, T0))
    w.write(Received(T0 + 1, "softtwin/f1/y", b"abc", "text/plain", None, T0))
    w.finish({})
    with open(tmp_path / "s.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    chans = {c.topic: c for c in summary.channels.values()}
    for topic in ("softtwin/f1/x", "softtwin/f1/y"):
        assert chans[topic].schema_id == 0
        assert chans[topic].metadata[layout.META_PAYLOAD] == layout.PAYLOAD_UNKNOWN
    assert chans["softtwin/f1/x"].metadata[layout.META_ENCODING] == "application/cdr;nobody_msgs/msg/Nothing"


def test_type_change_refused_and_counted(tmp_path, registry):
    w = make_writer(tmp_path, registry)
    w.write(sensor_sample(registry, 0))
    with pytest.raises(TypeChangedError, match="differs"):
        w.write(Received(T0 + 5, "softtwin/f1/sensors/raw", b"zz", "application/json", None, T0))
    w.write(sensor_sample(registry, 1))
    assert w.type_changes["softtwin/f1/sensors/raw"] == 1
    w.finish({})
    timeline = Timeline([tmp_path / "s.mcap"])
    assert len(list(timeline.samples())) == 2


def test_refuses_to_overwrite(tmp_path, registry):
    (tmp_path / "s.mcap").write_bytes(b"precious")
    with pytest.raises(OutputError, match="already exists"):
        make_writer(tmp_path, registry)
    assert (tmp_path / "s.mcap").read_bytes() == b"precious"


def test_split_by_size_repeats_latched_and_replays_as_one_timeline(tmp_path, registry):
    w = make_writer(tmp_path, registry, split_size_bytes=64 * 1024, compression="none")
    topo = Received(T0, "softtwin/f1/mesh/topology", b"latched-topology", "zenoh/bytes", None, T0)
    w.write(topo)
    n = 0
    for i in range(1, 3000):
        w.write(sensor_sample(registry, i))
        n += 1
        if w.due_split():
            w.split({})
    files = w.finish({})
    assert len(files) >= 3
    assert [f.name for f in files][:2] == ["s-0000.mcap", "s-0001.mcap"]
    manifest = json.loads((tmp_path / "s.session.json").read_text())
    assert manifest["finished"] and manifest["files"] == [f.name for f in files]
    for f in files:
        with open(f, "rb") as fh:
            topics = [c.topic for _, c, _ in make_reader(fh).iter_messages()]
        assert topics[0] == "softtwin/f1/mesh/topology", f"latched state missing at the head of {f.name}"
    timeline = Timeline([tmp_path / "s.session.json"])
    samples = list(timeline.samples())
    timeline.close()
    assert len(samples) == n + 1
    assert sum(s.key.endswith("topology") for s in samples) == 1
    seqs = [s.sequence for s in samples if s.key.endswith("raw")]
    assert seqs == list(range(1, 3000))
    single = Timeline([files[1]])
    assert next(iter(single.samples())).key.endswith("topology")
    single.close()


def test_flushed_active_file_is_recoverable(tmp_path, registry):
    from softtwin.mcapio.recover import recover

    w = make_writer(tmp_path, registry, flush_interval_s=0.001)
    for i in range(200):
        w.write(sensor_sample(registry, i))
    assert w.flush_if_due(1e12)
    copy = tmp_path / "copy.mcap.active"
    shutil.copy(tmp_path / "s.mcap.active", copy)
    report = recover(copy)
    with open(report.dst, "rb") as f:
        seqs = [m.sequence for _, c, m in make_reader(f).iter_messages() if c.topic.endswith("raw")]
    assert seqs == list(range(200))
    w.finish({})


def test_seek_state_is_the_latest_of_each_key(tmp_path, registry):
    w = make_writer(tmp_path, registry)
    for i in range(500):
        w.write(sensor_sample(registry, i))
        if i % 100 == 0:
            w.write(Received(T0 + i * 1_000_000 + 1, "softtwin/f1/truth/markers", b"m%d" % i, "zenoh/bytes", None, T0))
    w.finish({})
    timeline = Timeline([tmp_path / "s.mcap"])
    t = T0 + 250 * 1_000_000
    state = {s.key: s for s in timeline.latest_before(t)}
    assert state["softtwin/f1/sensors/raw"].sequence == 249
    assert state["softtwin/f1/truth/markers"].payload == b"m200"
    assert next(iter(timeline.samples(t))).sequence == 250
    timeline.close()
