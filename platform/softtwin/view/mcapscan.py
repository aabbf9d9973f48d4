"""The messages of a recording chunk by chunk, as payload bytes per channel: the file conversion's reader.

`scan` walks the chunk index of each file of a `Timeline` in file order, skips chunks that hold none of the
wanted channels, decompresses each other chunk once (zstd, lz4 or none) and hands its messages back per
channel: the payloads of the channel laid end to end in one bytes object, with their sizes, log and publish
times and indexes (the index of the message among the timeline's accepted messages, in file order, as
`Timeline.samples(file_order=True)` numbers them). Latched messages that a split session repeats at the head
of a file come once, as `Timeline.samples` gives them. One chunk is held at a time, so memory does not grow
with the recording. A file without a chunk index (an unchunked MCAP) is not read here: `chunked(timeline)`
says whether every file has one.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from typing import Iterator

import lz4.frame
import numpy as np
import zstandard

from softtwin.mcapio.records import CorruptRecordError

_HEAD = struct.Struct("<BQ")
_MSG = struct.Struct("<HIQQ")
_OP_CHUNK, _OP_MESSAGE = 0x06, 0x05


@dataclass
class ChannelRows:
    """The messages of one channel in one chunk."""

    topic: str
    encoding: str
    payload: bytes = b""
    sizes: list = field(default_factory=list)
    log_ns: list = field(default_factory=list)
    pub_ns: list = field(default_factory=list)
    index: list = field(default_factory=list)
    starts: list = field(default_factory=list)  # in `data`, for the topics read in place
    data: bytes = b""


def chunked(timeline) -> bool:
    return all(f.summary.chunk_indexes or not f.message_count for f in timeline.files)


class _Buffers:
    """The file read and decompression buffers, reused chunk after chunk: a fresh 1 MiB bytes object per chunk
    cost more in page faults than the decompression itself."""

    def __init__(self) -> None:
        self.record = bytearray(0)
        self.data = bytearray(0)
        self._zstd = None

    def read(self, handle, offset: int, length: int) -> memoryview:
        if len(self.record) < length:
            self.record = bytearray(max(length, 2 * len(self.record)))
        handle.seek(offset)
        mv = memoryview(self.record)[:length]
        got = handle.readinto(mv)
        if got != length:
            raise CorruptRecordError(f"chunk at {offset}: {got} of {length} bytes")
        return mv

    def decompress(self, compression: str, src: memoryview, usize: int) -> memoryview:
        if compression == "":
            return src
        if len(self.data) < usize:
            self.data = bytearray(max(usize, 2 * len(self.data)))
        out = memoryview(self.data)[:usize]
        if compression == "zstd":
            if self._zstd is None:

                self._zstd = zstandard.ZstdDecompressor()
            got = 0
            with self._zstd.stream_reader(src) as reader:
                while got < usize:
                    n = reader.readinto(out[got:])
                    if not n:
                        break
                    got += n
                extra = reader.read(1) if got == usize else b""
        elif compression == "lz4":

            data = lz4.frame.decompress(bytes(src))
            got, extra = len(data), b""
            if got == usize:
                out[:] = data
        else:
            raise CorruptRecordError(f"unsupported chunk compression {compression!r}")
        if got != usize or extra:
            raise CorruptRecordError(f"chunk decompresses to {'more than ' if extra else ''}{got} bytes, its "
                                     f"header says {usize}")
        return out


_CHUNK_HEAD = struct.Struct("<QQQII")


def _chunk(mv: memoryview) -> tuple[str, int, memoryview]:
    """(compression, uncompressed size, compressed data) of a Chunk record (with its 9-byte record header)."""
    try:
        _start, _end, usize, _crc, clen = _CHUNK_HEAD.unpack_from(mv, 9)
        pos = 9 + _CHUNK_HEAD.size
        compression = bytes(mv[pos:pos + clen]).decode("utf-8")
        pos += clen
        (rlen,) = struct.unpack_from("<Q", mv, pos)
        pos += 8
    except (struct.error, UnicodeDecodeError) as exc:
        raise CorruptRecordError(f"chunk record does not parse ({exc})") from None
    if pos + rlen > len(mv):
        raise CorruptRecordError("chunk data runs past the end of the record")
    return compression, usize, mv[pos:pos + rlen]


def scan(timeline, wanted: set[str], views: frozenset[str] = frozenset()) -> Iterator[tuple[int, list[ChannelRows]]]:
    """(accepted messages in the chunk, the wanted channels' rows) per chunk, in file order. For a topic in
    `views` the payloads are not copied: `data` is the chunk's data and `starts` where each payload begins
    (valid until the next chunk is read: the buffer is reused)."""
    accepted = set(timeline.topics())
    repeats = set().union(*(f.repeats for f in timeline.files)) if len(timeline.files) > 1 else set()
    emitted: set = set()
    buffers = _Buffers()
    index = 0
    for f in timeline.files:
        chans = {cid: ch for cid, ch in f.channels.items() if not ch.companion and ch.topic in accepted}
        keep = {cid for cid, ch in chans.items() if ch.topic in wanted}
        for ci in sorted(f.summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            present = ci.message_index_offsets.keys() if ci.message_index_offsets else None
            if present is not None and not (present & keep):
                continue
            record = buffers.read(f.handle, ci.chunk_start_offset, ci.chunk_length)
            if len(record) < _HEAD.size or record[0] != _OP_CHUNK:
                raise CorruptRecordError(f"{f.path}: no chunk at offset {ci.chunk_start_offset}")
            compression, usize, compressed = _chunk(record)
            data = buffers.decompress(compression, compressed, usize)
            found: dict[int, list] = {}  # channel -> [(payload start, size, log, publish, index), ...]
            n, pos, end = 0, 0, len(data)
            unpack_head, unpack_msg = _HEAD.unpack_from, _MSG.unpack_from
            while pos < end:
                op, length = unpack_head(data, pos)
                body = pos + 9
                pos = body + length
                if op != _OP_MESSAGE or pos > end:
                    continue
                cid, seq, log_ns, pub_ns = unpack_msg(data, body)
                if cid not in chans:
                    continue
                if repeats:
                    ident = (chans[cid].topic, log_ns, seq)
                    if ident in repeats:
                        if ident in emitted:
                            continue
                        emitted.add(ident)
                n += 1
                index += 1
                if cid in keep:
                    lst = found.get(cid)
                    if lst is None:
                        lst = found[cid] = []
                    lst.append((body + 22, length - 22, log_ns, pub_ns, index - 1))
            if pos > end:
                raise CorruptRecordError(f"{f.path}: a record runs past the end of the chunk at "
                                         f"{ci.chunk_start_offset}")
            out = []
            for cid, lst in found.items():
                starts, sizes, logs, pubs, idx = (list(c) for c in zip(*lst))
                r = ChannelRows(chans[cid].topic, chans[cid].encoding, sizes=sizes, log_ns=logs, pub_ns=pubs,
                                index=idx)
                if r.topic in views:
                    r.data, r.starts = data, starts
                else:
                    r.payload = b"".join([data[s:s + k] for s, k in zip(starts, sizes)])
                out.append(r)
            yield n, out


def as_arrays(r: ChannelRows) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    return (np.asarray(r.sizes, dtype=np.int64), np.asarray(r.log_ns, dtype=np.int64),
            np.asarray(r.pub_ns, dtype=np.int64), np.asarray(r.index, dtype=np.int64))
