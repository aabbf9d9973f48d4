"""Malformed payloads: every failure is a DecodeError (a MessageError), never another exception."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from softtwin import msgs
from softtwin.msgs import DecodeError, MessageError


def _decode_or_error(reg, t, data):
    """Decode; return the message or the DecodeError. Any other exception fails the test."""
    try:
        return reg.decode(t, data)
    except DecodeError as e:
        assert str(e).startswith(reg.canonical(t)), str(e)
        return e


def _sample(test_registry, helpers, t, seed=1):
    rng = np.random.default_rng(seed)
    msg = helpers.random_message(test_registry, t, rng, max_len=4)
    return test_registry.encode(t, msg)


def test_truncated_at_every_offset(test_registry, helpers):
    for t in test_registry.type_names():
        data = _sample(test_registry, helpers, t)
        for cut in range(len(data)):  # every byte we write is read back: every prefix fails
            assert isinstance(_decode_or_error(test_registry, t, data[:cut]), DecodeError), (t, cut)
        assert not isinstance(_decode_or_error(test_registry, t, data), DecodeError)


def test_truncated_errors_name_the_field(registry):
    data = registry.encode(msgs.MARKER_SET, {"header": msgs.header(5, "base"), "positions": np.arange(30.0)})
    with pytest.raises(DecodeError) as info:
        registry.decode(msgs.MARKER_SET, data[:-8])
    assert info.value.field == "positions" and "needs 240 bytes" in str(info.value)
    with pytest.raises(DecodeError) as info:
        registry.decode(msgs.MARKER_SET, data[:6])
    assert info.value.field == "header.stamp.sec"
    with pytest.raises(DecodeError, match="shorter than the 4-byte CDR header"):
        registry.decode(msgs.MARKER_SET, b"\x00\x01")


def test_random_bytes(test_registry):
    rng = np.random.default_rng(3)
    for t in test_registry.type_names():
        for _ in range(60):
            n = int(rng.integers(0, 200))
            body = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
            _decode_or_error(test_registry, t, body)
            _decode_or_error(test_registry, t, b"\x00\x01\x00\x00" + body)
            # mostly-zero bodies with a few random bytes reach deeper into the message
            sparse = bytearray(n)
            for i in rng.integers(0, max(n, 1), 3):
                if n:
                    sparse[i] = int(rng.integers(0, 256))
            _decode_or_error(test_registry, t, b"\x00\x01\x00\x00" + bytes(sparse))


def test_bit_flips(test_registry, helpers):
    rng = np.random.default_rng(4)
    for t in test_registry.type_names():
        data = bytearray(_sample(test_registry, helpers, t, seed=5))
        for _ in range(200):
            corrupt = bytearray(data)
            i = int(rng.integers(4, len(corrupt))) if len(corrupt) > 4 else 0
            corrupt[i] ^= 1 << int(rng.integers(8))
            _decode_or_error(test_registry, t, bytes(corrupt))


@pytest.mark.parametrize("head", [b"\x00\x03\x00\x00", b"\x00\x07\x00\x00", b"\x01\x01\x00\x00", b"\xff\xff\xff\xff",
                                  b"\x00\x02\x00\x00", b"\x00\x0b\x00\x00"])
def test_wrong_encapsulation_header(registry, head):
    data = registry.encode(msgs.SENSOR_FRAME, {"values": [1.0]})
    with pytest.raises(DecodeError, match="unsupported CDR encapsulation"):
        registry.decode(msgs.SENSOR_FRAME, head + data[4:])


def test_absurd_lengths(test_registry, helpers):
    """Every 4-byte word of a payload replaced by 2^31 or 2^32-1: errors, no huge allocation."""
    for t in test_registry.type_names():
        data = _sample(test_registry, helpers, t, seed=9)
        for pos in range(4, len(data) - 3, 4):
            for value in (2**31, 2**32 - 1, 0x7FFFFFFF):
                patched = data[:pos] + struct.pack("<I", value) + data[pos + 4 :]
                _decode_or_error(test_registry, t, patched)


def test_absurd_array_length_is_reported(registry):
    data = registry.encode(msgs.SENSOR_FRAME, {"values": [1.0, 2.0]})
    pos = data.rindex(struct.pack("<I", 2))
    patched = data[:pos] + struct.pack("<I", 2**31) + data[pos + 4 :]
    with pytest.raises(DecodeError) as info:
        registry.decode(msgs.SENSOR_FRAME, patched)
    assert info.value.field == "values" and "2147483648" in str(info.value)
    names = registry.encode(msgs.SENSOR_FRAME, {"channel_names": ["a"]})
    pos = names.index(struct.pack("<I", 1) + struct.pack("<I", 2))
    patched = names[:pos] + struct.pack("<I", 2**31) + names[pos + 4 :]
    with pytest.raises(DecodeError, match="strings cannot fit") as info:
        registry.decode(msgs.SENSOR_FRAME, patched)
    assert info.value.field == "channel_names"


def test_bad_strings(registry):
    good = registry.encode(msgs.MESH_VERTICES, {"mesh_id": "abc"})
    at = good.index(b"abc")
    with pytest.raises(DecodeError, match="invalid UTF-8") as info:
        registry.decode(msgs.MESH_VERTICES, good[:at] + b"\xff\xfe\xfd" + good[at + 3 :])
    assert info.value.field == "mesh_id"
    with pytest.raises(DecodeError, match="not NUL-terminated"):
        registry.decode(msgs.MESH_VERTICES, good[:at] + b"abcd" + good[at + 4 :])
    with pytest.raises(DecodeError, match="exceeds the"):
        registry.decode(msgs.MESH_VERTICES, good[:at - 4] + struct.pack("<I", 1000) + good[at:])


def test_bounds_enforced_on_decode(test_registry):
    t = "st_test_msgs/msg/AllArrays"
    ok = test_registry.encode(t, {"bounded_i32": [1, 2, 3, 4, 5]})
    pos = ok.index(struct.pack("<I", 5) + struct.pack("<i", 1))
    with pytest.raises(DecodeError, match="bound of 5"):
        test_registry.decode(t, ok[:pos] + struct.pack("<I", 6) + ok[pos + 4 :] + struct.pack("<i", 6))
    t = "st_test_msgs/msg/AllPrimitives"
    ok = test_registry.encode(t, {"bounded_s": "12345678"})
    pos = ok.index(b"12345678")
    bad = ok[: pos - 4] + struct.pack("<I", 10) + b"123456789\x00"
    with pytest.raises(DecodeError, match="bound of 8"):
        test_registry.decode(t, bad)


def test_trailing_bytes(registry):
    data = registry.encode(msgs.SENSOR_FRAME, {"source": "sim"})
    for pad in range(4):  # DDS implementations may pad the payload to 4 bytes
        registry.decode(msgs.SENSOR_FRAME, data + b"\x00" * pad)
    with pytest.raises(DecodeError, match="unexpected bytes after the end"):
        registry.decode(msgs.SENSOR_FRAME, data + b"\x00" * 4)


def test_not_bytes(registry):
    for bad in (None, "payload", 12, 1.5, object()):
        with pytest.raises(DecodeError, match="expected bytes"):
            registry.decode(msgs.SENSOR_FRAME, bad)


def test_errors_are_value_errors():
    assert issubclass(DecodeError, MessageError) and issubclass(MessageError, ValueError)
