"""Random bytes into the parser, thousands of seeded cases: only Frame or FrameError ever come out."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from softtwin.acquisition import BoardProtocol, Frame, FrameError, Reason, parse_response

CASES = 6000


def _valid(rng, p: BoardProtocol) -> bytes:
    counts = rng.integers(0, p.max_count + 1, size=p.n_inputs)
    return p.encode_frame(counts)


def _mutate(rng, data: bytes, alphabet: bytes) -> bytes:
    b = bytearray(data)
    for _ in range(int(rng.integers(1, 4))):
        op = int(rng.integers(5))
        at = int(rng.integers(len(b) + 1))
        if op == 0 and b:                                     # flip a byte
            b[min(at, len(b) - 1)] = int(rng.integers(256))
        elif op == 1:                                         # insert from the protocol's own alphabet
            b[at:at] = bytes([alphabet[int(rng.integers(len(alphabet)))]])
        elif op == 2 and b:                                   # delete a run
            del b[at:at + int(rng.integers(1, 6))]
        elif op == 3:                                         # truncate
            del b[at:]
        else:                                                 # splice random bytes
            b[at:at] = bytes(rng.integers(0, 256, size=int(rng.integers(1, 8)), dtype=np.uint8))
    return bytes(b)


def _case(rng, p: BoardProtocol) -> bytes:
    kind = int(rng.integers(4))
    alphabet = b"0123456789,-+. \t\r\nax" + p.line_ending
    if kind == 0:
        return bytes(rng.integers(0, 256, size=int(rng.integers(0, 160)), dtype=np.uint8))
    if kind == 1:
        return bytes(rng.choice(np.frombuffer(alphabet, np.uint8), size=int(rng.integers(0, 160))))
    return _mutate(rng, _valid(rng, p), alphabet)


def _check(result, p: BoardProtocol, stats: Counter) -> None:
    if isinstance(result, Frame):
        stats["frame"] += 1
        c = result.counts
        assert c.dtype == np.float64 and c.shape == (p.n_inputs,)
        assert np.all(np.isfinite(c)) and c.min() >= 0 and c.max() <= p.max_count
        assert np.all(c == np.rint(c))
    else:
        assert type(result) is FrameError
        assert isinstance(result.reason, Reason) and result.reason is not Reason.DEVICE_GONE
        assert isinstance(result.detail, str) and isinstance(result.raw, bytes) and len(result.raw) <= 64
        assert result.line is None or 0 <= result.line < p.sensors
        str(result)
        stats[result.reason] += 1


@pytest.mark.parametrize("proto", [
    BoardProtocol(),
    BoardProtocol(sensors=2, channels=("r", "g", "b"), line_ending=b"\n", max_count=1023, request=b"?"),
    BoardProtocol(sensors=3, channels=("x",), line_ending=b"\r"),
], ids=["2018-board", "lf-2x3", "cr-3x1"])
def test_fuzz_parser_only_returns_typed_results(proto):
    rng = np.random.default_rng(20180622)
    stats: Counter = Counter()
    for _ in range(CASES):
        data = _case(rng, proto)
        try:
            result = parse_response(data, proto)
        except Exception as exc:  # pragma: no cover - the point of the test
            pytest.fail(f"parser raised {type(exc).__name__}: {exc} on {data!r}")
        _check(result, proto, stats)
    # the fuzz reaches every classification the parser can make
    expected = {Reason.GARBAGE, Reason.PARTIAL_LINE, Reason.FIELD_COUNT, Reason.NOT_A_NUMBER, Reason.OUT_OF_RANGE,
                Reason.TIMEOUT}
    if proto.n_channels > 1:
        expected.add(Reason.BOOT_MESSAGE)
    else:
        expected.discard(Reason.FIELD_COUNT)  # one field per line: a line always has the right count
    assert expected <= set(stats), stats
    assert stats["frame"] > 0


def test_fuzzed_good_frames_match_a_strict_reference():
    """Where a mutated answer still parses, it must agree with a plain reimplementation."""
    p = BoardProtocol()
    rng = np.random.default_rng(7)
    checked = 0
    for _ in range(CASES):
        data = _mutate(rng, _valid(rng, p), b"0123456789,\r\n")
        result = parse_response(data, p)
        lines = data.split(b"\r\n")
        if len(lines) <= p.sensors:
            assert isinstance(result, FrameError)
            continue
        try:
            ref = [int(f) for line in lines[:p.sensors] for f in line.split(b",")]
            ok = (all(len(line.split(b",")) == 4 for line in lines[:p.sensors])
                  and all(line.replace(b",", b"").isdigit() for line in lines[:p.sensors])
                  and all(0 <= v <= p.max_count for v in ref))
        except ValueError:
            ok = False
        if ok:
            assert isinstance(result, Frame), (data, result)
            np.testing.assert_array_equal(result.counts, ref)
            checked += 1
        else:
            assert isinstance(result, FrameError), (data, result)
    assert checked > 100
