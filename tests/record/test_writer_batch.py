"""SessionWriter.write_batch against write, sample by sample: the same messages, companions and counters
for every kind of sample (softtwin sequence, none, foreign bytes, latched, changed type, gaps, restarts)."""

from __future__ import annotations

from mcap.reader import make_reader

from softtwin.bus.attachment import seq_attachment
from softtwin.record.writer import Received, SessionWriter, TypeChangedError, WriterConfig

T0 = 1_700_000_000_000_000_000
RAW = "softtwin/b1/sensors/raw"
MESH = "softtwin/b1/mesh/topology"
OTHER = "softtwin/b1/markers"


def _samples(registry) -> list[Received]:
    sensor = registry.zenoh_encoding("softtwin_msgs/msg/SensorFrame")
    out = []
    seqs = [*range(10), 15, 16, 3, 4, 2**32 - 1, 0, 1]  # a gap of 4, a restart, a wrap
    for n, seq in enumerate(seqs):
        t = T0 + n * 1000
        out.append(Received(t, RAW, bytes([n]) * 64, sensor, seq_attachment(seq), t - 7, "src" if n % 8 == 0 else None))
        out.append(Received(t + 1, OTHER, b"m%d" % n, "zenoh/bytes", None if n % 5 else b"foreign", t - 3))
        if n % 6 == 0:
            out.append(Received(t + 2, MESH, b"topology%d" % n, "zenoh/bytes", seq_attachment(n), t - 1))
    out.insert(9, Received(T0 + 5, RAW, b"other type", "text/plain", seq_attachment(7), T0))
    return out


def _write(tmp_path, registry, batched: bool, name: str):
    cfg = WriterConfig(output=tmp_path / name, chunk_size_bytes=1024, fsync=False)
    w = SessionWriter(cfg, registry, "sid", {}, latched=lambda key: key == MESH)
    samples = _samples(registry)
    if batched:
        for start in range(0, len(samples), 7):
            w.write_batch(samples[start:start + 7])
    else:
        for rec in samples:
            try:
                w.write(rec)
            except TypeChangedError:
                pass
    files = w.finish({})
    with open(files[0], "rb") as f:
        messages = [(ch.topic, m.log_time, m.publish_time, m.sequence, m.data)
                    for _, ch, m in make_reader(f).iter_messages(log_time_order=False)]
    counters = (dict(w.written), w.written_total, dict(w.type_changes), dict(w.sequence_gaps),
                dict(w.sequence_restarts))
    return messages, counters


def test_batches_write_what_single_writes_write(tmp_path, registry):
    batched = _write(tmp_path, registry, True, "batched.mcap")
    single = _write(tmp_path, registry, False, "single.mcap")
    assert batched == single
    messages, (written, total, type_changes, gaps, restarts) = batched
    assert type_changes == {RAW: 1} and gaps == {RAW: 5, MESH: 10} and restarts == {RAW: 2}
    # markers began with a foreign attachment: each of its samples has a companion record, not counted
    assert written == {RAW: 17, OTHER: 17, MESH: 3} and total == len(messages) - 17
    raw = [m for m in messages if m[0] == RAW]
    assert [m[3] for m in raw] == [*range(10), 15, 16, 3, 4, 2**32 - 1, 0, 1]
    assert all(m[2] == m[1] - 7 for m in raw)
