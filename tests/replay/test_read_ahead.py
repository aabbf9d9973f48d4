"""The player's read-ahead: every sample in order, a bounded lead, reading errors raised to the play loop."""

from __future__ import annotations

import time

import pytest

from softtwin.replay.player import _ReadAhead
from softtwin.replay.timeline import ReplaySample


def _samples(n: int, fail_at: int | None = None, size: int = 8):
    for i in range(n):
        if i == fail_at:
            raise ValueError("corrupt chunk")
        yield ReplaySample(i, i, "softtwin/f1/x", bytes(size), "zenoh/bytes", None, i)


def _drain(ahead: _ReadAhead) -> list[int]:
    out = []
    while True:
        try:
            out.append(ahead.next().log_time_ns)
        except StopIteration:
            return out


def test_yields_every_sample_in_order_then_stops():
    ahead = _ReadAhead(_samples(5000), max_samples=64)
    assert _drain(ahead) == list(range(5000))
    ahead.close()


def test_lead_is_bounded_in_samples_and_bytes():
    ahead = _ReadAhead(_samples(1000, size=1000), max_samples=50, max_bytes=10_000)
    deadline = time.monotonic() + 5
    while len(ahead._queue) < 11 and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.05)
    assert len(ahead._queue) <= 12  # the byte bound (10 kB of 1 kB samples) is hit before the 50 samples
    ahead.close()
    assert not ahead._thread.is_alive()


def test_a_reading_error_reaches_the_play_loop_after_the_samples_before_it():
    ahead = _ReadAhead(_samples(100, fail_at=40))
    got = []
    with pytest.raises(ValueError, match="corrupt chunk"):
        while True:
            got.append(ahead.next().log_time_ns)
    assert got == list(range(40))
    ahead.close()
