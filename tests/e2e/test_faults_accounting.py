"""The bookkeeping the fault tests rely on, without processes: sequence gaps, clock offsets,
continuing an unfinished session, the free-space guard, and their refusals of bad input."""

from __future__ import annotations

import errno
import json

import pytest
from mcap.reader import make_reader

from softtwin.bus.attachment import SEQ_MODULO, seq_attachment
from softtwin.mcapio.recover import recover
from softtwin.record.clocks import ClockOffsets
from softtwin.record.files import OutputError
from softtwin.record.writer import DiskFullError, Received, SessionWriter, WriterConfig

KEY = "softtwin/f1/sensors/raw"
T0 = 1_700_000_000_000_000_000


def _sample(registry, seq: int, i: int = 0) -> Received:
    payload = registry.encode("softtwin_msgs/msg/SensorFrame", {
        "header": {"stamp": {"sec": 1_700_000_000, "nanosec": i}, "frame_id": "f1"}, "source": "sim",
        "sample_index": i, "channel_names": ["a"], "units": ["count"], "values": [float(i)]})
    return Received(T0 + i * 1000, KEY, payload, registry.zenoh_encoding("softtwin_msgs/msg/SensorFrame"),
                    seq_attachment(seq), T0 + i * 1000)


def _writer(path, registry, **kw) -> SessionWriter:
    return SessionWriter(WriterConfig(output=path, chunk_size_bytes=4096, fsync=False, **kw), registry, "sid-new", {})


def test_sequence_gaps_count_missing_numbers_and_restarts_apart(tmp_path, registry):
    w = _writer(tmp_path / "g.mcap", registry)
    for i, seq in enumerate([0, 1, 2, 5, 6, 10, 3, 4, SEQ_MODULO - 1, 0, 1]):
        w.write(_sample(registry, seq, i))
    w.finish({})
    # 3-4 and 7-9 missing (5); back to 3 = a restarted publisher; 4 -> 2**32-1 is a restart too; the wrap is not
    assert w.sequence_gaps[KEY] == 2 + 3
    assert w.sequence_restarts[KEY] == 2


def test_clock_offsets_median_per_source():
    class Stamp:
        def __init__(self, ident):
            self.ident = ident

        def get_id(self):
            return self.ident

    offsets = ClockOffsets(every=1)
    for i in range(101):
        offsets.note(Stamp("aa"), "k/a", 10_000 + i, 10_000 - 2_500_000_000)  # source 2.5 s behind
        offsets.note(Stamp("bb"), "k/b", 10_000, 10_000 + 1_500_000_000 + i)  # source 1.5 s ahead
    offsets.note(None, "k/c", 1, 0)  # no timestamp: nothing to measure
    stats = offsets.stats()
    doc = json.loads(stats["clock_offsets"])
    assert set(doc) == {"aa", "bb"}
    assert doc["aa"]["median_ns"] == 2_500_000_050 and doc["aa"]["keys"] == ["k/a"]
    assert doc["bb"]["median_ns"] == -1_500_000_050 and doc["bb"]["samples"] == 101
    assert stats["clock_offset_ns.aa"] == "2500000050"
    assert ClockOffsets().stats() == {}
    with pytest.raises(ValueError):
        ClockOffsets(every=0)


def test_an_unfinished_single_file_continues_in_split_1_with_its_id_and_sequence(tmp_path, registry):
    out = tmp_path / "s.mcap"
    first = SessionWriter(WriterConfig(output=out, chunk_size_bytes=4096, fsync=False), registry, "sid-old", {})
    for i in range(20):
        first.write(_sample(registry, i, i))
    first._file_flush()  # what the flush interval does; then the process "dies" without finishing:
    first._file.handle.close()  # the lock goes with it, no summary, no stats
    recover(out.with_name("s.mcap.active"))  # what start-up recovery does
    out.with_name("s.mcap.active").unlink()

    second = _writer(out, registry, resume=True)
    assert second.session_id == "sid-old" and second.resumed.next_index == 1
    second.write(_sample(registry, 25, 25))  # 20..24 lost while no recorder ran
    files = second.finish({})
    assert files == [out, tmp_path / "s-0001.mcap"] and second.sequence_gaps[KEY] == 5
    manifest = json.loads((tmp_path / "s.session.json").read_text())
    assert manifest == {"session_id": "sid-old", "name": "s", "files": ["s.mcap", "s-0001.mcap"], "finished": True}
    with open(files[1], "rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert meta["softtwin.session"]["split_index"] == "1" and meta["softtwin.session"]["resumed_at_split"] == "1"
    # finished now: a third start refuses the name
    with pytest.raises(OutputError, match="already exists"):
        _writer(out, registry, resume=True)


def test_resume_refuses_a_corrupt_manifest_and_a_file_still_being_written(tmp_path, registry):
    (tmp_path / "m.session.json").write_text("{ not json")
    with pytest.raises(OutputError, match="manifest is unreadable"):
        _writer(tmp_path / "m.mcap", registry, resume=True, split_size_bytes=1 << 20)
    live = _writer(tmp_path / "busy.mcap", registry, split_size_bytes=1 << 20)
    with pytest.raises(OutputError, match="another recorder is writing it"):
        _writer(tmp_path / "busy.mcap", registry, resume=True, split_size_bytes=1 << 20)
    live.finish({})


def test_a_reserve_larger_than_the_disk_is_refused_before_any_file_is_made(tmp_path, registry):
    with pytest.raises(DiskFullError) as caught:
        _writer(tmp_path / "big.mcap", registry, disk_reserve_bytes=1 << 60)
    assert caught.value.errno == errno.ENOSPC and "disk full (ENOSPC)" in str(caught.value)
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(ValueError, match="disk reserve"):
        WriterConfig(output=tmp_path / "x.mcap", disk_reserve_bytes=-1)
