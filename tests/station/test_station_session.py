"""Full sessions against the emulated station over a pseudo-terminal, recorded to MCAP and read back."""

import math
import time

import numpy as np
import pytest
from mcap.reader import make_reader

from softtwin.bus.ports import free_port
from softtwin.bus.session import BusConfig, open_session
from softtwin.msgs import SchemaRegistry, stamp_to_ns
from softtwin.profiles import load_profile
from softtwin.station.references import ReferenceConfig, ReferenceSequence
from softtwin.station.session import SessionConfig, StationSession

REG = SchemaRegistry.default()
# generous timeouts and no frame dropping: this machine is shared and loaded; the loop's figures are
# measured by `softtwin bench session`, not here
LOADED = dict(timeout_s=0.09, camera_max_pending=1000)


def _run(tmp_path, **kwargs):
    profile = load_profile("flex-finger")
    cfg = SessionConfig(output=tmp_path / "s.mcap", **{**LOADED, **kwargs})
    session = open_session(BusConfig(multicast=False, listen=(f"tcp/127.0.0.1:{free_port()}",)))
    try:
        station = StationSession(session, profile, "flex1", cfg, REG, {"test": "yes"})
        try:
            summary = station.run()
        finally:
            result = station.close()
    finally:
        session.close()
    return summary, result, cfg.output


def _read(path):
    """Decoded messages per stream (stream name after softtwin/flex1/), and the file's summary."""
    out: dict[str, list] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            stream = channel.topic.split("/", 2)[2]
            out.setdefault(stream, []).append(REG.decode(schema.name, message.data))
    return out, summary


def test_full_session_every_stream_at_10_hz_with_increasing_stamps(tmp_path):
    refs = ReferenceConfig(low_bar=0.8, high_bar=1.5, hold_s=(0.5, 1.0), seed=4)
    summary, result, path = _run(tmp_path, duration_s=4.0, references=refs)
    assert summary["ended"] == "duration"
    assert [str(path)] == [str(p) for p in result["files"]]
    streams, mcap_summary = _read(path)
    assert mcap_summary is not None and mcap_summary.statistics.message_count > 0   # finalized, indexed
    assert set(streams) == {"sensors/raw", "camera/image", "camera/radius", "truth/radius"}
    raw = streams["sensors/raw"]
    # every tick of the 10 Hz grid is either a request or counted as skipped (no wall-clock threshold here:
    # how many requests a loaded machine manages is `softtwin bench session`'s business)
    assert summary["ticks"] == 40 and summary["requests"] + summary["skipped_ticks"] == 40
    assert len(raw) == summary["samples"] >= 3
    stamps = {name: [stamp_to_ns(m["header"]["stamp"]) for m in msgs] for name, msgs in streams.items()}
    for name, st in stamps.items():
        assert all(b > a for a, b in zip(st, st[1:])), f"{name}: stamps not increasing"
    # every frame, radius and truth carries the stamp of a sample (synchronous, not resampled)
    raw_stamps = set(stamps["sensors/raw"])
    for name in ("camera/image", "camera/radius", "truth/radius"):
        assert set(stamps[name]) <= raw_stamps, name
    assert len(stamps["truth/radius"]) >= 0.9 * len(raw)
    # frames are best effort (a worker process; on a loaded machine it may not finish them all)
    assert len(stamps["camera/image"]) == len(stamps["camera/radius"]) == summary["camera"]["frames"] >= 0.5 * len(raw)
    # the frame: channels, units, source; the board's counter increases; the reference follows the sequence
    first = raw[0]
    assert first["channel_names"] == ["board_time", "pressure", "strain", "valve_duty", "reference"]
    assert first["units"] == ["s", "bar", "V", "1", "bar"] and first["source"] == "station:emulated"
    idx = [m["sample_index"] for m in raw]
    assert all(b > a for a, b in zip(idx, idx[1:]))
    values = np.array([m["values"] for m in raw])
    assert np.all(np.diff(values[:, 0]) > 0)                        # board time
    levels = {ReferenceSequence(refs).at(t) for t in np.arange(0.0, 6.0, 0.05)}
    used = set(np.round(values[:, 4], 3))
    assert used and used <= levels                                  # the board follows the sequence
    assert values[:, 3].max() <= 0.7 + 1e-9                         # valve duty limit
    assert values[-1, 1] > 0.05                                     # the chamber was inflated
    # the camera measured the curvature the plant really had
    truth = {stamp_to_ns(m["header"]["stamp"]): m for m in streams["truth/radius"]}
    pairs = [(truth[stamp_to_ns(m["header"]["stamp"])]["curvature_per_mm"], m["curvature_per_mm"])
             for m in streams["camera/radius"] if m["status"] == 0 and stamp_to_ns(m["header"]["stamp"]) in truth]
    assert len(pairs) >= 1
    true_k, cam_k = np.array(pairs).T
    # within 10 % (2 % in the working range, radius < 250 mm), or 3e-4 1/mm for a finger nearly straight
    assert np.all(np.abs(cam_k - true_k) <= 0.1 * true_k + 3e-4), np.c_[true_k, cam_k]
    assert all(m["source"] == "sim" for m in streams["truth/radius"])
    image = streams["camera/image"][0]
    assert image["format"] == "jpeg" and bytes(image["data"][:2]) == b"\xff\xd8"
    t = summary["timing"]
    assert t["intervals"] == summary["requests"] - 1 and math.isfinite(t["jitter_p99_ms"])


def test_a_board_that_stops_answering_ends_the_session_with_the_file_finalized(tmp_path):
    summary, _, path = _run(tmp_path, duration_s=30.0, camera="none", emulator_hang_after_s=1.0, max_failures=6)
    assert summary["ended"] == "station stopped answering"
    assert summary["client"]["errors"]["timeout"] >= 6
    assert summary["client"]["consecutive_failures"] >= 6
    assert summary["emulator"]["ignored_lines"] >= 6
    assert summary["requests"] < 100
    streams, mcap_summary = _read(path)
    assert mcap_summary is not None
    assert len(streams["sensors/raw"]) == summary["samples"] >= 1
    assert not (tmp_path / "s.mcap.active").exists()


def test_garbage_on_the_line_is_counted_and_the_session_continues(tmp_path):
    summary, _, path = _run(tmp_path, duration_s=3.0, camera="none", emulator_fault_rate=0.3, seed=7)
    assert summary["ended"] == "duration"
    faults = summary["emulator"]["faults"]
    assert sum(faults.values()) >= 1
    errors = summary["client"]["errors"]
    assert sum(errors.values()) >= sum(n for k, n in faults.items() if k != "garbage")
    streams, _ = _read(path)
    assert 0 < len(streams["sensors/raw"]) == summary["samples"] <= summary["requests"]


def test_steps_and_bad_configs(tmp_path):
    with pytest.raises(ValueError, match="renders the emulated finger"):
        SessionConfig(port="/dev/ttyACM0", camera="sim")
    with pytest.raises(ValueError, match="device:N"):
        SessionConfig(camera="webcam")
    with pytest.raises(ValueError, match="--duration"):
        SessionConfig(duration_s=0)
    with pytest.raises(ValueError, match="emulated"):
        SessionConfig(port="/dev/ttyACM0", camera="none", emulator_fault_rate=0.1)
    with pytest.raises(ValueError, match="timeout"):
        SessionConfig(timeout_s=0.2)


def test_realtime_scheduling_is_applied_or_reported_and_restored(tmp_path):
    import os

    def fifo_threads() -> set[int]:
        out = set()
        for tid in os.listdir("/proc/self/task"):
            try:
                if os.sched_getscheduler(int(tid)) == os.SCHED_FIFO:
                    out.add(int(tid))
            except ProcessLookupError:
                pass
        return out

    before = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
    fifo_before = fifo_threads()   # what earlier code in this process left is not this session's to change
    summary, _, _ = _run(tmp_path, duration_s=1.0, camera="none", realtime_priority=1)
    assert summary["realtime"].startswith("SCHED_FIFO priority 1, ") or summary["realtime"].startswith("not permitted")
    assert (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority) == before
    # every other thread is back to what it was (a helper thread still winding down may take a moment)
    deadline = time.monotonic() + 2.0
    while fifo_threads() - fifo_before and time.monotonic() < deadline:
        time.sleep(0.05)
    extra = fifo_threads() - fifo_before
    assert not extra, [(t, open(f"/proc/self/task/{t}/comm").read().strip()) for t in extra]
    assert summary["samples"] >= 1


def test_bench_session_reports_its_figures():
    from softtwin_bench.station import format_session_bench, run_session_bench

    r = run_session_bench(1.0, cases=("none",))
    c = r["none"]
    assert c["requests"] >= 1 and c["samples"] <= c["requests"] and c["recorded"] >= c["samples"]
    assert c["jitter_p99_ms"] >= c["jitter_p50_ms"] >= 0
    # the bare pyserial loop ran beside it against its own emulator process (figures, not speed)
    b = c["bare"]
    assert b["requests"] >= 2 and 1 <= b["answers"] <= b["requests"] and b["rate_hz"] > 0
    assert b["jitter_max_ms"] >= b["jitter_p99_ms"] >= b["jitter_p50_ms"] > 0
    for k in ("p50", "p99", "max"):
        assert c["ratio_to_bare"][k] == pytest.approx(c[f"jitter_{k}_ms"] / b[f"jitter_{k}_ms"])
    text = format_session_bench(r)
    assert "camera none" in text and "bare pyserial loop" in text and "ours/bare jitter" in text
    with pytest.raises(ValueError):
        run_session_bench(0.0)


def test_jitter_ratios_are_none_without_a_bare_figure():
    from softtwin_bench.station import jitter_ratios

    ours = {"jitter_p50_ms": 0.5, "jitter_p99_ms": 3.0, "jitter_max_ms": 4.0}
    assert jitter_ratios(ours, {"jitter_p50_ms": 0.25, "jitter_p99_ms": 0.0}) == {"p50": 2.0, "p99": None,
                                                                                  "max": None}
