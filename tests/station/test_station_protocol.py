"""The station protocol: round trips, and garbage of every kind gives typed errors, never exceptions."""

import math

import numpy as np
import pytest

from softtwin.station import protocol as P


def _lines(data):
    sp = P.LineSplitter()
    return sp, sp.feed(data)


def test_round_trips():
    s = P.Sample(41, 12.345, 1.2, 1.2345, 0.7, 1.25)
    assert P.parse_board_line(P.encode_sample(s)) == s
    open_loop = P.parse_board_line(P.encode_sample(P.Sample(0, 0.0, 0.0, 1.0, 0.2, math.nan)))
    assert math.isnan(open_loop.reference_bar)
    assert P.parse_host_line(P.encode_reference(1.5)) == P.SetReference(1.5)
    assert P.parse_host_line(P.encode_duty(0.25)) == P.SetDuty(0.25)
    assert P.parse_host_line(P.encode_sample_request()) == P.SampleRequest()
    assert P.parse_board_line(P.encode_ack(P.Ack("REF", 1.5))) == P.Ack("REF", 1.5)
    assert P.parse_board_line(P.encode_refusal("range")) == P.BoardRefusal("range")
    assert P.encode_sample_request() == b"$SMP*" + b"%02X" % P.checksum(b"SMP") + b"\r\n"
    assert len(P.encode_sample(P.Sample(10**9, 99999.999, 2.5, 3.3, 1.0, 2.5))) < P.MAX_LINE_BYTES


def test_splitter_keeps_lines_across_chunks_and_reports_the_rest():
    data = P.encode_sample(P.Sample(1, 1.0, 1.0, 1.0, 0.5, 1.0)) + P.encode_reference(1.0)
    sp = P.LineSplitter()
    out = []
    for i in range(len(data)):
        out += sp.feed(data[i:i + 1])
    assert [P.parse_board_line(x) for x in out[:1]] == [P.Sample(1, 1.0, 1.0, 1.0, 0.5, 1.0)]
    assert P.parse_host_line(out[1]) == P.SetReference(1.0)
    sp.feed(b"$SMP,1,2")
    assert sp.pending == b"$SMP,1,2"   # a cut line stays pending, never parsed
    sp.clear()
    assert sp.pending == b""
    assert _lines(b"\r\n\n\r\n")[1] == []


def test_overlong_line_is_reported_once_and_the_next_line_survives():
    good = P.encode_sample_request()
    sp, out = _lines(b"$" + b"9" * 500 + b"\n" + good)
    assert isinstance(out[0], P.ProtocolError) and out[0].fault is P.Fault.OVERLONG
    assert len(out) == 2 and P.parse_host_line(out[1]) == P.SampleRequest()
    assert P.unframe(b"$" + b"1" * 200).fault is P.Fault.OVERLONG


@pytest.mark.parametrize("line, fault", [
    (b"SMP*00", P.Fault.GARBAGE),
    (b"$SM\x00P*00", P.Fault.GARBAGE),
    (b"\xff\xfe$SMP", P.Fault.GARBAGE),
    (b"$SMP", P.Fault.CHECKSUM),
    (b"$SMP*0", P.Fault.CHECKSUM),
    (b"$SMP*ZZ", P.Fault.CHECKSUM),
    (b"$SMP*00", P.Fault.CHECKSUM),
])
def test_bad_frames(line, fault):
    for parse in (P.parse_board_line, P.parse_host_line):
        err = parse(line)
        assert isinstance(err, P.ProtocolError) and err.fault is fault, (line, err)
        assert len(err.raw) <= 48


@pytest.mark.parametrize("body, fault", [
    ("REF", P.Fault.SYNTAX), ("REF,1,2", P.Fault.SYNTAX), ("REF,abc", P.Fault.SYNTAX), ("REF,nan", P.Fault.SYNTAX),
    ("REF,inf", P.Fault.SYNTAX), ("REF,-0.1", P.Fault.RANGE), ("REF,9", P.Fault.RANGE), ("DUT,0.71", P.Fault.RANGE),
    ("SMP,1", P.Fault.SYNTAX), ("FOO,1", P.Fault.UNKNOWN), ("", P.Fault.UNKNOWN),
])
def test_bad_host_commands(body, fault):
    err = P.parse_host_line(P.frame(body))
    assert isinstance(err, P.ProtocolError) and err.fault is fault, (body, err)


@pytest.mark.parametrize("body, fault", [
    ("SMP,1,2,3", P.Fault.SYNTAX), ("SMP,-1,1,1,1,0.5,1", P.Fault.SYNTAX), ("SMP,x,1,1,1,0.5,1", P.Fault.SYNTAX),
    ("SMP,1,1,abc,1,0.5,1", P.Fault.SYNTAX), ("SMP,1,-1,1,1,0.5,1", P.Fault.RANGE),
    ("SMP,1,1,1,1,1.5,1", P.Fault.RANGE), ("SMP,1,1,nan,1,0.5,1", P.Fault.RANGE),
    ("ACK,XYZ,1", P.Fault.SYNTAX), ("ACK,REF", P.Fault.SYNTAX), ("HELLO", P.Fault.UNKNOWN),
])
def test_bad_board_answers(body, fault):
    err = P.parse_board_line(P.frame(body))
    assert isinstance(err, P.ProtocolError) and err.fault is fault, (body, err)
    assert str(err).startswith(fault.value)


def test_random_bytes_never_raise_and_rarely_pass():
    rng = np.random.default_rng(6)
    passed = 0
    for _ in range(300):
        data = bytes(rng.integers(0, 256, size=int(rng.integers(1, 400))).astype(np.uint8))
        sp = P.LineSplitter()
        for item in sp.feed(data) + [sp.pending]:
            if isinstance(item, P.ProtocolError):
                continue
            for parse in (P.parse_board_line, P.parse_host_line):
                if not isinstance(parse(item), P.ProtocolError):
                    passed += 1
    assert passed == 0


def test_single_bit_flips_are_caught_by_the_checksum():
    line = P.encode_sample(P.Sample(7, 3.5, 1.1, 1.5, 0.3, 1.0)).rstrip(b"\r\n")
    for i in range(1, line.index(b"*")):
        for bit in range(7):
            bad = bytearray(line)
            bad[i] ^= 1 << bit
            assert isinstance(P.parse_board_line(bytes(bad)), P.ProtocolError)
