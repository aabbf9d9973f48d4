"""BatchWriter.add_messages writes the very bytes mcap's Writer.add_message writes for the same calls."""

from __future__ import annotations

import io
import random

import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from softtwin.mcapio.batch_writer import BatchWriter


def _messages(rng: random.Random, n: int, channels: list[int]) -> list[tuple[int, int, bytes, int, int]]:
    out, t = [], 1_700_000_000_000_000_000
    for i in range(n):
        t += rng.randint(-2000, 5000)  # log times not monotonic: chunk and file start/end are min/max
        size = rng.choice((0, 1, 64, 300, 5000, 70_000))
        out.append((rng.choice(channels), t, rng.randbytes(size), t - rng.randint(0, 10**6), i % 7))
    return out


def _write(cls, messages, batches: list[int], chunk_size: int, compression) -> bytes:
    buf = io.BytesIO()
    w = cls(buf, chunk_size=chunk_size, compression=compression)
    w.start(profile="ros2", library="test")
    schema = w.register_schema("s", "ros2msg", b"int32 x")
    channels = [w.register_channel(f"t/{k}", "cdr", schema) for k in range(3)]
    assert channels == [1, 2, 3]
    i = 0
    for size in batches:
        part = messages[i:i + size]
        i += size
        if cls is BatchWriter:
            w.add_messages(part)
        else:
            for m in part:
                w.add_message(*m)
        w.add_metadata("between", {"i": str(i)})
    w.finish()
    return buf.getvalue()


@pytest.mark.parametrize("chunk_size", [1024, 64 * 1024, 1 << 20])
@pytest.mark.parametrize("compression", [CompressionType.ZSTD, CompressionType.NONE])
def test_same_bytes_as_add_message(chunk_size, compression):
    rng = random.Random(chunk_size)
    messages = _messages(rng, 600, [1, 2, 3])
    batches = [1, 0, 17, 200, 3, 379]
    ours = _write(BatchWriter, messages, batches, chunk_size, compression)
    assert ours == _write(Writer, messages, batches, chunk_size, compression)
    got = [(m.channel_id, m.log_time, m.data, m.publish_time, m.sequence)
           for _, _, m in make_reader(io.BytesIO(ours)).iter_messages(log_time_order=False)]
    assert got == messages


def test_mixed_with_add_message_in_one_chunk():
    rng = random.Random(3)
    messages = _messages(rng, 50, [1, 2])
    outs = []
    for batched in (True, False):
        buf = io.BytesIO()
        w = BatchWriter(buf, chunk_size=1 << 20)
        w.start()
        w.register_channel("a", "x", 0)
        w.register_channel("b", "x", 0)
        for k in range(0, 50, 10):
            w.add_message(*messages[k])
            if batched:
                w.add_messages(messages[k + 1:k + 10])
            else:
                for m in messages[k + 1:k + 10]:
                    w.add_message(*m)
        w.finish()
        outs.append(buf.getvalue())
    assert outs[0] == outs[1]


def test_this_mcap_takes_the_fast_path_and_another_falls_back_to_add_message(monkeypatch):
    rng = random.Random(5)
    messages = _messages(rng, 80, [1, 2, 3])
    buf = io.BytesIO()
    w = BatchWriter(buf, chunk_size=64 * 1024)
    w.start()
    assert w._open_chunk() is not None           # the installed mcap has the private state packed into
    # an mcap whose Writer keeps other internals: the same file through add_message, no AttributeError
    monkeypatch.setattr("softtwin.mcapio.batch_writer._WRITER_STATE", ("_Writer__no_such_state",))
    assert w._open_chunk() is None
    w.finish()
    ours = _write(BatchWriter, messages, [80], 64 * 1024, CompressionType.ZSTD)
    assert ours == _write(Writer, messages, [80], 64 * 1024, CompressionType.ZSTD)
