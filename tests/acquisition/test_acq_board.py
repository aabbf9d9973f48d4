"""SensorBoard against the firmware emulator over a real pty: frames, faults, unplug, timing."""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import replace

import numpy as np
import pytest
from acq_helpers import TEST_TIMEOUT_S, make_board

from softtwin.acquisition import BoardProtocol, Frame, FrameError, Reason, SensorBoard
from softtwin.acquisition.emulator import RANDOM_FAULTS, BoardEmulator, Fault

LINE_FAULTS = [f for f in Fault if f is not Fault.UNPLUG]


def read_good(board: SensorBoard, emulator: BoardEmulator) -> Frame:
    r = board.read_frame()
    assert isinstance(r, Frame), r
    np.testing.assert_array_equal(r.counts, emulator.sent[-1].counts)
    return r


def test_clean_frames_parse_to_the_emulators_counts(board, emulator):
    results = [board.read_frame() for _ in range(200)]
    assert all(isinstance(r, Frame) for r in results)
    sent = list(emulator.sent)
    assert len(sent) == 200
    for r, s in zip(results, sent):
        np.testing.assert_array_equal(r.counts, s.counts)
        assert s.fault is None
    stamps = [r.stamp_ns for r in results]
    assert stamps == sorted(stamps) and abs(stamps[0] - time.time_ns()) < 10e9
    c = board.counters
    assert (c.requests, c.frames, c.dropped, c.connects) == (200, 200, 0, 1)
    assert 0 < c.last_read_s < TEST_TIMEOUT_S
    # the default signal moves, slowly, inside the profile's ranges
    counts = np.array([s.counts for s in sent], dtype=float)
    lo, hi = np.array(emulator.ranges).T
    assert np.all(counts >= lo - 1) and np.all(counts <= hi + 1)


@pytest.mark.parametrize("fault", LINE_FAULTS, ids=lambda f: f.value)
def test_each_fault_is_counted_dropped_and_the_next_frame_read(board, emulator, fault):
    read_good(board, emulator)
    emulator.inject(fault)
    r = board.read_frame()
    assert isinstance(r, FrameError), r
    assert r.reason is fault.reason, r
    c = board.counters
    assert c.count(fault.reason) == 1 and c.dropped == 1
    assert sum(c.by_reason().values()) == 1
    assert c.last_error == str(r)
    for _ in range(3):
        read_good(board, emulator)
    assert c.frames == 4 and c.requests == 5


def test_random_faults_stay_in_step_with_the_emulator(tmp_path, profile, proto):
    """A long run with 30 % faults: every answer is classified as the fault the emulator made,
    and every good frame is exactly the frame the emulator sent for that request."""
    proto = replace(proto, timeout_s=0.08)  # about a dozen silences and cut lines wait for the timeout
    with BoardEmulator(proto, ranges=profile.sensors.range_counts, link=tmp_path / "b", fault_rate=0.3,
                       faults=RANDOM_FAULTS, seed=3) as emu:
        board = make_board(emu.path, proto)
        results = [board.read_frame() for _ in range(150)]
        board.close()
    sent = list(emu.sent)
    assert len(sent) == 150 and len({s.fault for s in sent if s.fault}) == len(RANDOM_FAULTS)
    for r, s in zip(results, sent):
        if s.fault is None:
            assert isinstance(r, Frame), (r, s.data)
            np.testing.assert_array_equal(r.counts, s.counts)
        else:
            assert isinstance(r, FrameError) and r.reason is s.fault.reason, (r, s.fault, s.data)
    c = board.counters
    for f in RANDOM_FAULTS:
        assert c.count(f.reason) == emu.fault_counts[f]
    assert c.frames + c.dropped == 150 == c.requests


def test_unplug_for_a_second_reconnects_and_resumes(board, emulator):
    read_good(board, emulator)
    emulator.unplug(1.0)
    t0 = time.monotonic()
    longest_call = 0.0
    results = []
    while time.monotonic() - t0 < 5:
        t = time.monotonic()
        r = board.read_frame()
        longest_call = max(longest_call, time.monotonic() - t)
        results.append(r)
        if isinstance(r, Frame):
            break
    back_after = time.monotonic() - t0
    assert isinstance(results[-1], Frame), "frames did not resume"
    np.testing.assert_array_equal(results[-1].counts, emulator.sent[-1].counts)
    assert 0.95 < back_after < 1.0 + 0.1 + 0.5          # the gap + at most one backoff step + slack
    assert all(r.reason is Reason.DEVICE_GONE for r in results[:-1])
    assert longest_call <= TEST_TIMEOUT_S + 0.1            # the loop is never blocked for long
    c = board.counters
    assert (c.disconnects, c.reconnects, c.connects) == (1, 1, 2)
    assert c.device_gone == len(results) - 1 and c.open_failures >= 1
    assert 0.9 < c.last_gap_s < 1.7 and c.gap_s == c.last_gap_s
    for _ in range(5):
        read_good(board, emulator)


def test_unplug_in_the_middle_of_a_request(board, emulator):
    read_good(board, emulator)
    emulator.unplug_s = 0.3
    emulator.inject(Fault.UNPLUG)
    r = board.read_frame()
    assert isinstance(r, FrameError) and r.reason is Reason.DEVICE_GONE
    deadline = time.monotonic() + 3
    while not isinstance(board.read_frame(), Frame):
        assert time.monotonic() < deadline
    assert board.counters.reconnects == 1
    read_good(board, emulator)


def test_board_waits_for_a_device_that_is_not_there_yet(tmp_path, profile, proto):
    board = make_board(tmp_path / "later", proto)
    r = board.read_frame()
    assert isinstance(r, FrameError) and r.reason is Reason.DEVICE_GONE
    assert not board.connected and board.counters.open_failures == 1
    with BoardEmulator(proto, ranges=profile.sensors.range_counts, link=tmp_path / "later") as emu:
        deadline = time.monotonic() + 3
        while not isinstance(r := board.read_frame(), Frame):
            assert time.monotonic() < deadline
        np.testing.assert_array_equal(r.counts, emu.sent[-1].counts)
    assert board.counters.disconnects == 0 and board.counters.connects == 1
    board.close()


def test_close_from_another_thread_ends_a_waiting_read(tmp_path, proto):
    board = make_board(tmp_path / "never", proto, reconnect_min_s=5, reconnect_max_s=5)
    board.read_frame()                                     # fails, next attempt in 5 s
    threading.Timer(0.1, board.close).start()
    t = time.monotonic()
    r = board.read_frame()
    assert time.monotonic() - t < 1.0
    assert r.reason is Reason.DEVICE_GONE
    assert board.read_frame().detail == "board closed"


def test_logging_is_rate_limited(tmp_path, profile, proto, caplog):
    with BoardEmulator(proto, ranges=profile.sensors.range_counts, link=tmp_path / "b", fault_rate=1.0,
                       faults=[Fault.GARBAGE, Fault.OUT_OF_RANGE], seed=5) as emu:
        board = make_board(emu.path, proto, quiet_s=0.001, log_interval_s=60)
        with caplog.at_level(logging.WARNING, logger="softtwin.acquisition.board"):
            results = [board.read_frame() for _ in range(100)]
        board.close()
    assert all(isinstance(r, FrameError) for r in results)
    assert board.counters.dropped == 100
    assert board.counters.garbage + board.counters.out_of_range == 100
    drops = [rec for rec in caplog.records if "dropped" in rec.getMessage()]
    assert len(drops) == 1


def test_counters_snapshot_for_diagnostics(board, emulator):
    read_good(board, emulator)
    snap = board.counters.snapshot()
    for reason in Reason:
        assert snap[reason.value] == 0
    assert snap["frames"] == 1 and isinstance(snap["last_error"], str)
    assert all(isinstance(v, (int, float, str)) for v in snap.values())


def test_loop_url_never_raises(proto):
    # loop:// echoes the request byte back: a line without an ending, never a frame, never an exception
    board = SensorBoard("loop://", proto)
    r = board.read_frame()
    assert isinstance(r, FrameError) and r.reason is Reason.PARTIAL_LINE
    board.close()


def test_baud_timing_of_a_frame_at_9600(tmp_path, profile, proto):
    """At 9600 baud, 4 lines of ~20 bytes plus the request byte take ~88 ms: ~11 frames/s at most."""
    with BoardEmulator(proto, ranges=profile.sensors.range_counts, link=tmp_path / "b", baud_timing=True) as emu:
        board = make_board(emu.path, proto)
        durations = []
        for _ in range(4):
            t = time.perf_counter()
            r = board.read_frame()
            durations.append(time.perf_counter() - t)
            assert isinstance(r, Frame)
        board.close()
        wire = proto.frame_time_s(emu.sent[-1].counts)
    assert 0.08 < wire < 0.1
    assert wire * 0.95 < float(np.median(durations)) < wire + 0.03


def test_from_profile_warns_that_9600_baud_cannot_carry_100_hz(profile, caplog):
    with caplog.at_level(logging.WARNING, logger="softtwin.acquisition.board"):
        board = SensorBoard.from_profile("loop://", profile)
    assert board.protocol == BoardProtocol.from_profile(profile)
    assert any("100 Hz" in r.getMessage() and "9600 baud" in r.getMessage() for r in caplog.records)
    board.close()
