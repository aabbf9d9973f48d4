"""The pure parser: good frames, every reason, limits, the timing budget."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from softtwin.acquisition import BoardProtocol, Frame, FrameError, Reason, parse_line, parse_response
from softtwin.profiles.profile import SensorSpec, SerialSpec

P = BoardProtocol()  # the 2018 board: 4 sensors x RGBC, "a", CR LF, 65535, 9600 baud
GOOD = [[1599, 3279, 4432, 9577], [1336, 1802, 2529, 6298], [1395, 1843, 2445, 6075], [991, 1364, 2020, 4876]]


def frame_bytes(rows=GOOD, eol=b"\r\n") -> bytes:
    return b"".join(b",".join(str(v).encode() for v in row) + eol for row in rows)


def test_clean_frame_is_sensor_major_float64():
    r = parse_response(frame_bytes(), P, stamp_ns=42)
    assert isinstance(r, Frame)
    assert r.counts.dtype == np.float64 and r.counts.shape == (16,)
    np.testing.assert_array_equal(r.counts, np.ravel(GOOD))
    np.testing.assert_array_equal(r.per_sensor()[3], GOOD[3])
    assert r.stamp_ns == 42


def test_protocol_from_profile(profile):
    p = BoardProtocol.from_profile(profile)
    assert (p.sensors, p.channels, p.request, p.line_ending) == (4, ("r", "g", "b", "c"), b"a", b"\r\n")
    assert (p.baud, p.timeout_s, p.max_count) == (9600, 1.0, 65535)
    assert p.n_inputs == profile.sensors.n_inputs == 16


def test_protocol_from_other_specs():
    sensors = SensorSpec(kind="rgb", count=2, channels=("r", "g", "b"), arc_s_mm=(1.0, 2.0),
                         range_counts=((0, 1),) * 6)
    p = BoardProtocol.from_specs(SerialSpec(baud=115200, request="?", line_ending="\n", max_count=1023), sensors)
    r = p.parse(b"1,2,3\n4,5,1023\n")
    assert isinstance(r, Frame)
    np.testing.assert_array_equal(r.counts, [1, 2, 3, 4, 5, 1023])
    assert p.parse(b"1,2,3\n4,5,1024\n").reason is Reason.OUT_OF_RANGE
    # a stray CR before a bare-LF ending is tolerated; with CR LF a lone LF is not a line ending
    assert isinstance(p.parse(b"1,2,3\r\n4,5,6\r\n"), Frame)
    assert P.parse(b"1,2,3,4\n" * 4).reason is Reason.GARBAGE


@pytest.mark.parametrize("data, reason, line", [
    (frame_bytes()[:30] + b"\xff\xfe" + frame_bytes()[30:], Reason.GARBAGE, 1),
    (b"\x00\x00" + frame_bytes(), Reason.GARBAGE, 0),
    (frame_bytes(GOOD[:3]) + b"991,13", Reason.PARTIAL_LINE, 3),
    (frame_bytes(GOOD[:3]) + b"991,13\r", Reason.PARTIAL_LINE, 3),
    (b"1599,32", Reason.PARTIAL_LINE, 0),
    (frame_bytes([[1, 2, 3]] + GOOD[1:]), Reason.FIELD_COUNT, 0),
    (frame_bytes(GOOD[:2] + [[1, 2, 3, 4, 5]] + GOOD[3:]), Reason.FIELD_COUNT, 2),
    (b"\r\n" + frame_bytes(GOOD[1:]), Reason.FIELD_COUNT, 0),
    (b"7\r\n" + frame_bytes(GOOD[1:]), Reason.FIELD_COUNT, 0),   # one number, but not a sensor index
    (frame_bytes(GOOD[:3]) + b"1,2,abc,4\r\n", Reason.NOT_A_NUMBER, 3),
    (b"1,2,12.5,4\r\n" + frame_bytes(GOOD[1:]), Reason.NOT_A_NUMBER, 0),
    (b"1,,3,4\r\n" + frame_bytes(GOOD[1:]), Reason.NOT_A_NUMBER, 0),
    (b"1,+2,3,4\r\n" + frame_bytes(GOOD[1:]), Reason.NOT_A_NUMBER, 0),
    (b"1,1_000,3,4\r\n" + frame_bytes(GOOD[1:]), Reason.NOT_A_NUMBER, 0),
    (b"1,2,3,1e3\r\n" + frame_bytes(GOOD[1:]), Reason.NOT_A_NUMBER, 0),
    (b"1,2,3,65536\r\n" + frame_bytes(GOOD[1:]), Reason.OUT_OF_RANGE, 0),
    (b"1,-2,3,4\r\n" + frame_bytes(GOOD[1:]), Reason.OUT_OF_RANGE, 0),
    (b"1,2,3," + b"9" * 5000 + b"\r\n" + frame_bytes(GOOD[1:]), Reason.OUT_OF_RANGE, 0),
    (b"", Reason.TIMEOUT, None),
    (frame_bytes(GOOD[:2]), Reason.TIMEOUT, 2),
    (b"2\r\n" + frame_bytes(), Reason.BOOT_MESSAGE, 0),
    (b"0\r\n3\r\n" + frame_bytes(), Reason.BOOT_MESSAGE, 0),
])
def test_each_problem_has_its_reason(data, reason, line):
    r = parse_response(data, P, stamp_ns=7)
    assert isinstance(r, FrameError), r
    assert r.reason is reason, r
    assert r.line == line
    assert r.stamp_ns == 7
    assert len(r.raw) <= 64
    assert reason.value in str(r)


def test_boundaries_and_tolerances():
    r = P.parse(b"0,65535,00012, 7 \r\n" + frame_bytes(GOOD[1:]))
    assert isinstance(r, Frame)
    np.testing.assert_array_equal(r.counts[:4], [0, 65535, 12, 7])
    # bytes after the frame (a late boot message, noise) are left for the reader to discard
    assert isinstance(P.parse(frame_bytes() + b"2\r\n\xff"), Frame)


def test_first_problem_wins():
    data = b"1,2,3\r\n1,2,x,4\r\n" + frame_bytes(GOOD[2:])
    assert P.parse(data).reason is Reason.FIELD_COUNT
    # a bad complete line beats the missing rest
    assert P.parse(b"1,2,x,4\r\n").reason is Reason.NOT_A_NUMBER


def test_parse_line_direct():
    np.testing.assert_array_equal(parse_line(b"1,2,3,4", P), [1, 2, 3, 4])
    err = parse_line(b"3", P, index=2)
    assert isinstance(err, FrameError) and err.reason is Reason.BOOT_MESSAGE and err.line == 2
    assert "sensor 3" in err.detail


def test_encode_round_trip():
    data = P.encode_frame(np.ravel(GOOD))
    assert data == frame_bytes()
    np.testing.assert_array_equal(P.parse(data).counts, np.ravel(GOOD))


def test_timing_budget_at_9600_baud():
    counts = np.ravel(GOOD)
    # request byte + 4 lines of 21, 21, 21, 20 bytes
    assert P.frame_bytes(counts) == 1 + 21 + 21 + 21 + 20
    assert P.frame_time_s(counts) == pytest.approx(84 * 10 / 9600)
    assert 11 < P.max_frame_rate_hz(counts) < 12
    assert P.frame_bytes() == 101                              # the longest frame: 4 x "65535,65535,65535,65535\r\n"
    assert P.max_frame_rate_hz() == pytest.approx(9600 / 1010)
    # the profile's 100 Hz needs 115200 baud
    assert replace(P, baud=115200).max_frame_rate_hz() > 100 > replace(P, baud=57600).max_frame_rate_hz()


def test_bad_protocols_are_refused():
    for kwargs in ({"request": b"ab"}, {"line_ending": b";"}, {"line_ending": b""}, {"sensors": 0},
                   {"channels": ()}, {"baud": 0}, {"timeout_s": 0}):
        with pytest.raises(ValueError):
            BoardProtocol(**kwargs)
