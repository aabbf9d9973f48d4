"""An mcap `Writer` that takes messages in batches, for the recorder's writer thread.

`Writer.add_message` builds a `Message` record object and writes it field by field through
`RecordBuilder` (about 4.5 us a message in Python, most of the recorder's time at 64 B); the
message index is written the same way, one `write8` per entry. Here a batch goes straight into the
open chunk's buffer, one packed header per message, and the index is packed in one call. The bytes
are the same as `add_message` gives for the same calls (tested), so every reader sees the file it
would see; the price is that this reaches into the `Writer`'s private state (mcap 1.x), which the
byte-identity test guards.
"""

from __future__ import annotations

import struct
from collections import Counter
from collections.abc import Sequence
from itertools import chain
from operator import itemgetter

from mcap.opcode import Opcode
from mcap.records import MessageIndex
from mcap.writer import Writer

#: opcode, record length, channel id, sequence, log time, publish time: a Message record up to its data
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")
_HEAD_BYTES = _MESSAGE_HEAD.size
_FIELDS_BYTES = _HEAD_BYTES - 9
_WRITER_STATE = ("_Writer__statistics", "_Writer__chunk_size", "_Writer__maybe_finalize_chunk")
_BUILDER_STATE = ("message_indices", "num_messages", "message_start_time", "message_end_time")
_channel_of = itemgetter(0)
_log_time_of = itemgetter(1)


class _PackedIndex(MessageIndex):
    """A message index written in one struct call instead of two `write8` calls per entry."""

    def write(self, stream) -> None:
        n = len(self.records)
        stream.start_record(Opcode.MESSAGE_INDEX)
        stream.write2(self.channel_id)
        stream.write4(n * 16)
        stream.write(struct.pack(f"<{2 * n}Q", *chain.from_iterable(self.records)))
        stream.finish_record()


class BatchWriter(Writer):
    """`Writer` plus `add_messages`; everything else (schemas, channels, metadata, finish) is the base's.

    Only for chunked files (the default): without chunking, or with an mcap whose private state differs,
    `add_messages` falls back to `add_message`.
    """

    def _open_chunk(self):
        """The open chunk's builder when this mcap's private state is the one the fast path packs into
        (mcap 1.x); None without chunking or where another mcap version has other internals: then every
        message goes through `add_message` (slower, the same file)."""
        builder = getattr(self, "_Writer__chunk_builder", None)
        if builder is None or not all(hasattr(self, name) for name in _WRITER_STATE) \
                or not all(hasattr(builder, name) for name in _BUILDER_STATE) \
                or not hasattr(getattr(builder, "record_writer", None), "_buffer"):
            return None
        return builder

    def add_messages(self, messages: Sequence[tuple[int, int, bytes, int, int]]) -> None:
        """Add (channel_id, log_time, data, publish_time, sequence) tuples, in order."""
        builder = self._open_chunk()
        if builder is None:
            for channel_id, log_time, data, publish_time, sequence in messages:
                self.add_message(channel_id, log_time, data, publish_time, sequence)
            return
        stats = self._Writer__statistics
        counts = stats.channel_message_counts
        chunk_size = self._Writer__chunk_size
        pack = _MESSAGE_HEAD.pack
        opcode = Opcode.MESSAGE
        i, n = 0, len(messages)
        rest = iter(messages)
        while i < n:
            indices = builder.message_indices
            buffer = builder.record_writer._buffer
            write = buffer.write
            pos = buffer.tell()
            first = builder.num_messages
            lo, hi = builder.message_start_time, builder.message_end_time
            if first == 0:
                lo = hi = messages[i][1]
            start = i
            for i, (channel_id, log_time, data, publish_time, sequence) in enumerate(rest, start):
                index = indices.get(channel_id)
                if index is None:
                    index = indices[channel_id] = _PackedIndex(channel_id=channel_id, records=[])
                index.records.append((log_time, pos))
                size = len(data)
                write(pack(opcode, _FIELDS_BYTES + size, channel_id, sequence, log_time, publish_time))
                write(data)
                pos += _HEAD_BYTES + size
                if pos > chunk_size:
                    break
            i += 1  # one past the last message taken
            done = i - start
            # counts and time range per segment, in C: no per-message Python for them
            segment = messages[start:i]
            for channel_id, count in Counter(map(_channel_of, segment)).items():
                counts[channel_id] += count
            times = list(map(_log_time_of, segment))
            lo, hi = min(lo, min(times)), max(hi, max(times))
            builder.num_messages = first + done
            builder.message_start_time, builder.message_end_time = lo, hi
            if stats.message_count == 0:
                stats.message_start_time, stats.message_end_time = lo, hi
            else:
                stats.message_start_time = min(stats.message_start_time, lo)
                stats.message_end_time = max(stats.message_end_time, hi)
            stats.message_count += done
            self._Writer__maybe_finalize_chunk()
