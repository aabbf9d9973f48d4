"""The recorder's queue over real Zenoh in one process: plain values only, the byte bound counting each
entry's overhead, drops by key when full, and a writer woken by the callback (no polling) once freed."""

from __future__ import annotations

import threading
import time

import zenoh
from mcap.reader import make_reader

from softtwin.bus.attachment import seq_attachment
from softtwin.record.recorder import ENTRY_OVERHEAD_BYTES, Recorder, RecorderConfig
from softtwin.record.writer import Received, WriterConfig

KEY = "softtwin/q1/sensors/raw"
ENCODING = "application/cdr;softtwin_msgs/msg/SensorFrame"


def _wait(predicate, timeout_s: float = 10.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


def test_full_queue_holds_plain_values_within_its_byte_bound_then_drains(tmp_path, zenoh_pair, registry):
    a, b, _ = zenoh_pair
    bound = 41 * (64 + ENTRY_OVERHEAD_BYTES)  # 40 queued + the one the writer holds (counted until written)
    cfg = RecorderConfig(writer=WriterConfig(output=tmp_path / "q.mcap", fsync=False), keyexprs=("softtwin/**",),
                         queue_max_bytes=bound, query_latched_timeout_s=0.05)
    rec = Recorder(a, cfg, registry)
    release = threading.Event()
    write_batch = rec._writer.write_batch

    def blocked(batch: list[Received], payload_bytes: int) -> None:
        release.wait()
        write_batch(batch, payload_bytes)

    rec._writer.write_batch = blocked
    pub = b.declare_publisher(KEY, encoding=zenoh.Encoding(ENCODING), congestion_control=zenoh.CongestionControl.BLOCK)
    assert _wait(lambda: pub.matching_status.matching)
    pub.put(bytes(64), attachment=seq_attachment(0))  # taken by the writer, which then blocks in write_batch
    assert _wait(lambda: rec.status()["received"] == 1 and rec.status()["queue_depth"] == 0)
    for i in range(1, 101):
        pub.put(bytes(64), attachment=seq_attachment(i))
    assert _wait(lambda: rec.status()["received"] == 101)
    st = rec.status()
    # the byte bound counts payload plus overhead: 40 entries fit, the rest is dropped and counted by key
    assert st["queue_depth"] == 40 and st["queue_bytes"] == bound
    assert rec.dropped_queue_full == {KEY: 60}
    with rec._lock:
        entries = list(rec._queue)
    for entry in entries:  # no Zenoh object in the queue: they would keep receive buffers alive
        assert type(entry) is Received
        assert {type(v) for v in entry} <= {int, str, bytes, type(None)}
        assert entry.encoding == ENCODING and entry.key == KEY and entry.publish_time_ns > 0
    sources = {e.source_id for e in entries if e.source_id is not None}
    assert len(sources) == 1 and sum(e.source_id is not None for e in entries) in (4, 5, 6)

    release.set()  # the writer goes on; nothing polls: it waits for the callback's signal or the flush
    assert _wait(lambda: rec.status()["written"] == 41 and rec.status()["queue_bytes"] == 0)
    pub.put(bytes(64), attachment=seq_attachment(101))  # an idle writer is woken by the sample
    assert _wait(lambda: rec.status()["written"] == 42)
    result = rec.stop()
    assert result["error"] is None
    stats = rec.stats()
    assert stats["dropped_queue_full"] == "60" and stats["dropped." + KEY] == "60"
    assert stats["queue_high_water"] == "40" and "clock_offsets" in stats
    with open(result["files"][0], "rb") as f:
        messages = list(make_reader(f).iter_messages())
    assert len(messages) == 42
    assert [m.sequence for _, _, m in messages] == [0, *range(1, 41), 101]
    pub.undeclare()


def test_a_changed_encoding_is_seen_then_stop_wakes_a_waiting_writer(tmp_path, zenoh_pair, registry):
    a, b, _ = zenoh_pair
    cfg = RecorderConfig(writer=WriterConfig(output=tmp_path / "m.mcap", fsync=False, flush_interval_s=60),
                         keyexprs=("softtwin/**",), query_latched_timeout_s=0.05)
    rec = Recorder(a, cfg, registry)
    cdr = b.declare_publisher(KEY, encoding=zenoh.Encoding(ENCODING))
    other = b.declare_publisher(KEY, encoding=zenoh.Encoding("application/json"))
    assert _wait(lambda: cdr.matching_status.matching and other.matching_status.matching)
    cdr.put(bytes(64), attachment=seq_attachment(0))
    assert _wait(lambda: rec.status()["written"] == 1)
    other.put(b"{}", attachment=seq_attachment(1))  # the per-key encoding cache must not hide the change
    cdr.put(bytes(64), attachment=seq_attachment(2))
    assert _wait(lambda: rec.status()["written"] + rec.status()["dropped"] == 3)
    assert rec.stats()["dropped_type_change"] == "1" and rec.status()["written"] == 2
    time.sleep(0.1)
    started = time.monotonic()
    result = rec.stop()  # the writer sleeps until its next flush (60 s): stop must wake it
    assert result["error"] is None and time.monotonic() - started < 30
    assert rec.stopped
    cdr.undeclare()
    other.undeclare()


def test_a_split_gives_freed_heap_back_once_the_writer_has_caught_up(tmp_path, zenoh_pair, registry, monkeypatch):
    """After a split the recorder calls malloc_trim once, when its queue is empty (not in the middle of
    the backlog that grew while the file was finalized), and not again until the next split."""
    import softtwin.record.recorder as recorder_module

    trims: list[int] = []
    a, b, _ = zenoh_pair
    cfg = RecorderConfig(writer=WriterConfig(output=tmp_path / "t.mcap", fsync=False, split_size_bytes=1 << 20),
                         keyexprs=("softtwin/**",), query_latched_timeout_s=0.05)
    rec = Recorder(a, cfg, registry)
    monkeypatch.setattr(recorder_module, "release_free_heap", lambda: trims.append(len(rec._queue)) or True)
    pub = b.declare_publisher(KEY, encoding=zenoh.Encoding(ENCODING), congestion_control=zenoh.CongestionControl.BLOCK)
    assert _wait(lambda: pub.matching_status.matching)
    pub.put(bytes(64), attachment=seq_attachment(0))
    assert _wait(lambda: rec.status()["written"] == 1)
    time.sleep(0.2)
    assert trims == []  # no split yet: nothing to give back
    assert len(rec.split()["finished"]) == 1
    pub.put(bytes(64), attachment=seq_attachment(1))
    assert _wait(lambda: rec.status()["written"] == 2 and trims)
    time.sleep(0.2)
    assert trims == [0]
    rec.stop()
    pub.undeclare()


def test_release_free_heap_gives_back_what_glibc_kept():
    """80 MB freed below a block still in use stays in the process until the trim returns its pages."""
    import pytest

    from softtwin.record import heap

    if heap._malloc_trim() is None:
        pytest.skip("this C library has no malloc_trim")

    def rss_mib() -> float:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * 4096 / 2**20

    blocks = [bytes(4000) + bytes([i % 256]) for i in range(20_000)]
    kept = blocks[-1]  # in use at the top of the heap: glibc cannot shrink the heap from its end
    del blocks
    before = rss_mib()
    assert heap.release_free_heap() is True
    assert before - rss_mib() > 40
    assert len(kept) == 4001
