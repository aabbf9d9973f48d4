import os

import pytest

from softtwin.bus.attachment import parse_seq, seq_attachment, unwrap_replayed, wrap_replayed


def test_seq_round_trip_and_wrap():
    for seq in (0, 1, 2**32 - 1):
        assert parse_seq(seq_attachment(seq)) == seq
    assert parse_seq(seq_attachment(2**32 + 5)) == 5


@pytest.mark.parametrize("garbage", [None, b"", b"stA1", b"stA1\x00\x00\x00", b"xxxxxxxx", b"stA1" + b"\x00" * 5,
                                     os.urandom(8)])
def test_parse_seq_garbage(garbage):
    assert parse_seq(garbage) is None or garbage[:4] == b"stA1"


@pytest.mark.parametrize("original", [None, b"", b"foreign", seq_attachment(42), b"stR1\x01nested"])
def test_replay_wrap_is_lossless(original):
    replayed, inner = unwrap_replayed(wrap_replayed(original))
    assert replayed and inner == original


def test_not_replayed():
    for att in (None, b"", b"stR1", seq_attachment(3)):
        assert unwrap_replayed(att) == (False, att)
