"""softtwin info, and session_files: finalized, truncated and split recordings."""

from __future__ import annotations

import argparse
import json

import pytest
from mcapio_gen import BASE_NS, cut, truth, write_manifest, write_recording

from softtwin.cli.info import add_arguments, format_info, info_as_dict, iso_utc, run
from softtwin.mcapio.inspection import NOT_FINALIZED, inspect_recording
from softtwin.mcapio.records import RecordingError
from softtwin.mcapio.recover import recover
from softtwin.mcapio.sessions import session_files

STATS = {
    "received_total": "130",
    "written_total": "118",
    "dropped_total": "12",
    "dropped_queue_full": "10",
    "dropped_type_change": "2",
    "decode_errors": "1",
    "dropped.softtwin/f1/mesh": "10",
    "dropped.softtwin/f1/armature": "2",
    "dropped.softtwin/f1/raw": "0",
    "received.softtwin/f1/mesh": "50",
    "received.softtwin/f1/armature": "62",
}


def by_topic(info):
    return {c.topic: c for c in info.channels}


def test_finalized_file(tmp_path):
    p = tmp_path / "rec.mcap"
    spec = write_recording(p, n=60, stats=STATS)
    info = inspect_recording(p)
    assert info.finalized and info.files[0].indexed and info.files[0].finalized
    ch = by_topic(info)
    assert set(ch) == {"softtwin/f1/armature", "softtwin/f1/raw", "softtwin/f1/markers"}
    for topic, c in ch.items():
        times = spec.times[topic]
        assert c.count == len(times)
        assert (c.first_ns, c.last_ns) == (min(times), max(times))
    arm = ch["softtwin/f1/armature"]
    assert arm.schema_name == "softtwin_msgs/msg/ArmaturePose" and arm.message_encoding == "cdr"
    assert arm.rate_hz == pytest.approx(100.0, rel=1e-3)
    assert arm.metadata["softtwin.payload"] == "ros2-cdr"
    assert ch["softtwin/f1/raw"].schema_name == "" and ch["softtwin/f1/raw"].payload == "unknown"
    # companion attachment channel listed apart, not counted as a data stream
    assert [c.topic for c in info.attachment_channels] == ["softtwin.attachment/softtwin/f1/armature"]
    assert info.message_count == sum(len(spec.times[t]) for t in ch)
    all_times = [t for ts in spec.times.values() for t in ts]
    assert (info.start_ns, info.end_ns) == (min(all_times), max(all_times))
    assert info.session["session_id"] == "sess-1"
    assert info.drops.total == 12
    assert info.drops.by_reason == {"queue_full": 10, "type_change": 2}
    assert info.drops.by_key == {"softtwin/f1/mesh": 10, "softtwin/f1/armature": 2}
    assert info.drops.decode_errors == 1
    assert [(a.name, a.media_type, a.size) for a in info.attachments] == [
        (n, m, len(d)) for n, m, d in spec.attachments]
    assert info.notes == []

    text = format_info(info)
    assert "softtwin/f1/armature" in text and "softtwin_msgs/msg/ArmaturePose" in text
    assert "100.00" in text
    assert "DROPPED 12 (queue_full 10, type_change 2)" in text
    assert "softtwin/f1/mesh" in text and "decode errors 1" in text
    assert "rig.yaml" in text and "application/yaml" in text
    assert "Attachment side channels" in text
    assert iso_utc(info.start_ns) in text and iso_utc(BASE_NS) == "2023-11-14T22:13:20.000000Z"
    assert NOT_FINALIZED not in text
    assert "softtwin.note" in text  # other metadata


def test_summary_and_scan_agree(tmp_path):
    """The fast path (summary) and the scan give the same description."""
    p = tmp_path / "rec.mcap"
    write_recording(p, n=80, stats=STATS, compression="lz4")
    t = truth(p)
    data_end = t.chunks[-1].end
    # a copy cut after every data record (summary gone): scanned
    q = cut(p, tmp_path / "rec2.mcap.active", t.size - 1)
    a, b = inspect_recording(p), inspect_recording(q)
    assert a.files[0].indexed and not b.files[0].indexed
    assert not b.finalized

    def strip(info):
        return [(c.topic, c.schema_name, c.message_encoding, c.count, c.first_ns, c.last_ns, c.metadata)
                for c in info.channels + info.attachment_channels]

    assert strip(a) == strip(b)
    assert [(m.name, m.data) for m in a.metadata] == [(m.name, m.data) for m in b.metadata]
    assert [(x.name, x.size) for x in a.attachments] == [(x.name, x.size) for x in b.attachments]
    assert data_end < t.size


def test_truncated_file(tmp_path):
    p = tmp_path / "rec.mcap"
    write_recording(p, n=80)
    t = truth(p)
    n = t.chunks[5].end + 17  # inside the 7th chunk
    q = cut(p, tmp_path / "live.mcap.active", n)
    info = inspect_recording(q)
    f = info.files[0]
    assert not f.finalized and not f.indexed
    assert f.unreadable_bytes > 0 and "truncated" in f.stop_reason
    text = format_info(info)
    assert NOT_FINALIZED in text
    # counts are what recover keeps
    rep = recover(q)
    assert f.messages == rep.messages
    rinfo = inspect_recording(rep.dst)
    assert rinfo.finalized
    assert [(c.topic, c.count, c.first_ns, c.last_ns) for c in rinfo.channels] == [
        (c.topic, c.count, c.first_ns, c.last_ns) for c in info.channels]
    assert any(m.name == "softtwin.recovery" for m in rinfo.metadata)


def make_session(tmp_path, last_active=False):
    folder = tmp_path / "sess"
    folder.mkdir()
    names, specs = [], []
    for k in range(3):
        name = f"S-{k:04d}.mcap"
        # cumulative session counters, as the recorder writes them into every split file
        stats = {"received_total": str(100 * (k + 1)), "written_total": str(100 * (k + 1) - k),
                 "dropped_total": str(k), "dropped_queue_full": str(k), "messages_in_file": "68"}
        stats.update({f"dropped.softtwin/f1/k{j}": str(j) for j in range(1, k + 1)})
        finish = not (last_active and k == 2)
        path = folder / (name + (".active" if not finish else ""))
        specs.append(write_recording(path, n=40, start_ns=BASE_NS + k * 1_000_000_000, split_index=k,
                                     stats=stats, finish=finish, chunk_size=600))
        names.append(name)
    manifest = write_manifest(folder, "S", names, finished=not last_active)
    return folder, manifest, specs


def test_split_session_manifest(tmp_path):
    folder, manifest, specs = make_session(tmp_path)
    assert session_files(manifest) == [folder / f"S-{k:04d}.mcap" for k in range(3)]
    info = inspect_recording(manifest)
    assert len(info.files) == 3 and info.finalized
    ch = by_topic(info)
    for topic, c in ch.items():
        times = [t for s in specs for t in s.times.get(topic, [])]
        assert c.count == len(times)
        assert (c.first_ns, c.last_ns) == (min(times), max(times))
    assert ch["softtwin/f1/armature"].count == 120
    assert info.start_ns == BASE_NS
    assert info.duration_s == pytest.approx(2.39 + 0.000002, abs=1e-3)
    # the last file's cumulative counters are the session's; per-file counts are summed
    assert info.stats["received_total"] == 300 and info.stats["written_total"] == 298
    assert info.stats["messages_in_file"] == 3 * 68
    assert info.drops.total == 2 and info.drops.by_reason == {"queue_full": 2}
    assert info.drops.by_key == {"softtwin/f1/k1": 1, "softtwin/f1/k2": 2}
    assert [m.data["split_index"] for m in info.metadata if m.name == "softtwin.session"] == ["0", "1", "2"]
    text = format_info(info)
    assert "3 files" in text and "split_index 0, 1, 2" in text and "DROPPED 2" in text
    # the folder and the list of files give the same timeline
    for other in (inspect_recording(folder), inspect_recording([folder / f"S-{k:04d}.mcap" for k in range(3)])):
        assert [(c.topic, c.count) for c in other.channels] == [(c.topic, c.count) for c in info.channels]
    # the same file twice is counted once
    assert inspect_recording([manifest, folder / "S-0001.mcap"]).message_count == info.message_count


def test_unfinished_split_session(tmp_path):
    folder, manifest, specs = make_session(tmp_path, last_active=True)
    files = session_files(manifest)
    assert files[-1].name == "S-0002.mcap.active"
    info = inspect_recording(manifest)
    assert not info.finalized
    assert any(NOT_FINALIZED in n for n in info.notes)
    assert any("no softtwin.stats record in S-0002.mcap.active" in n for n in info.notes)
    assert info.drops.total == 1
    assert by_topic(info)["softtwin/f1/armature"].count == 120  # flushed: every message there


def test_session_files_rules(tmp_path):
    a = tmp_path / "a.mcap"
    write_recording(a, n=5)
    assert session_files(a) == [a]
    folder = tmp_path / "f"
    folder.mkdir()
    for name in ("x-0001.mcap", "x-0000.mcap", "x-0002.mcap.active", "x-0001.mcap.active"):
        (folder / name).write_bytes(b"")
    assert [p.name for p in session_files(folder)] == ["x-0000.mcap", "x-0001.mcap", "x-0002.mcap.active"]
    with pytest.raises(RecordingError, match="no such"):
        session_files(tmp_path / "missing.mcap")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(RecordingError, match="no .mcap file"):
        session_files(empty)
    bad = tmp_path / "bad.session.json"
    bad.write_text("{nope")
    with pytest.raises(RecordingError, match="bad JSON"):
        session_files(bad)
    m = write_manifest(tmp_path, "gone", ["gone-0000.mcap"])
    with pytest.raises(RecordingError, match="gone-0000.mcap, which does not exist"):
        session_files(m)
    write_manifest(folder, "x", ["x-0000.mcap"])
    write_manifest(folder, "y", ["x-0001.mcap"])
    with pytest.raises(RecordingError, match="2 session manifests"):
        session_files(folder)


@pytest.mark.parametrize(
    "content, words",
    [(b"", "empty"), (b"just some text\n", "text"), (bytes(range(256)) * 4, "not an MCAP file")],
)
def test_info_garbage(tmp_path, content, words):
    p = tmp_path / "g.mcap"
    p.write_bytes(content)
    with pytest.raises(RecordingError, match=words):
        inspect_recording(p)


def test_info_magic_only_is_an_empty_unfinished_file(tmp_path):
    p = tmp_path / "new.mcap.active"
    p.write_bytes(b"\x89MCAP0\r\n")
    info = inspect_recording(p)
    assert info.message_count == 0 and not info.finalized
    assert "only the MCAP magic" in format_info(info)


def parse(*argv):
    p = argparse.ArgumentParser(prog="softtwin info")
    add_arguments(p)
    return p.parse_args(list(argv))


def test_cli_table_json_and_errors(tmp_path, capsys):
    folder, manifest, _ = make_session(tmp_path)
    assert run(parse(str(manifest))) == 0
    out = capsys.readouterr().out
    assert "softtwin/f1/armature" in out
    assert run(parse(str(manifest), "--json")) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["finalized"] is True and len(doc["files"]) == 3
    arm = next(c for c in doc["channels"] if c["topic"] == "softtwin/f1/armature")
    assert arm["count"] == 120 and arm["first"].endswith("Z")
    assert doc["drops"]["total"] == 2
    assert doc == info_as_dict(inspect_recording(manifest))
    bad = tmp_path / "bad.mcap"
    bad.write_text("hello")
    assert run(parse(str(bad))) == 2
    err = capsys.readouterr().err
    assert err.startswith("softtwin info: error:") and err.count("\n") == 1 and "Traceback" not in err
    assert run(parse(str(tmp_path / "nope.mcap"))) == 2
    assert "no such" in capsys.readouterr().err


def test_finalized_but_still_active(tmp_path):
    p = tmp_path / "done.mcap.active"
    write_recording(p, n=10)
    info = inspect_recording(p)
    assert info.finalized and info.files[0].indexed
    assert any("still named .active" in n for n in info.notes)


def test_stats_of_different_sessions_are_summed(tmp_path):
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    write_recording(a, n=10, session_id="one", stats={"received_total": "10", "dropped_total": "1",
                                                      "dropped.softtwin/f1/x": "1", "type_change.softtwin/f1/y": "2"})
    write_recording(b, n=10, session_id="two", start_ns=BASE_NS + 10**9,
                    stats={"received_total": "20", "dropped_total": "2", "dropped.softtwin/f1/x": "2",
                           "error": "disk full"})
    info = inspect_recording([a, b])
    assert info.stats["received_total"] == 30 and info.drops.total == 3
    assert info.drops.by_key == {"softtwin/f1/x": 3, "softtwin/f1/y": 2}
    assert any("2 different sessions" in n for n in info.notes)
    assert "recorder error: disk full" in format_info(info)
