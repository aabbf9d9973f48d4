"""Shared helpers of the MCAP file tools.

- :class:`RecordingError`: the one exception the tools raise for a file they cannot use
  (not MCAP, empty, missing, unreadable manifest, ...), with a message meant for a person.
- :func:`session_files`: the files of a recording, given a single ``.mcap`` (or
  ``.mcap.active``), a split-session manifest ``NAME.session.json`` or a folder, so that a
  split session is treated as one timeline by info, recover and the replayer.
- :func:`open_mcap` and :class:`RecordScanner`: read the top-level records of an MCAP file
  one by one, stopping cleanly (with a reason and an offset) at the first truncated or
  corrupt record instead of raising from deep inside the ``mcap`` library.
- :func:`parse_record`, :func:`parse_chunk`, :func:`decode_chunk`: strict parsers built on
  the ``mcap`` record classes; every failure is a :class:`CorruptRecord`.
- :func:`read_summary`: the summary section of a finalized file (or ``None``).
"""

from __future__ import annotations

import io
import json
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, Iterator, NamedTuple

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.summary import Summary

__all__ = [
    "MAGIC",
    "ATTACHMENT_TOPIC_PREFIX",
    "RecordingError",
    "OutputExistsError",
    "CorruptRecord",
    "RawRecord",
    "MessageHead",
    "RecordScanner",
    "session_files",
    "open_mcap",
    "parse_record",
    "parse_chunk",
    "decode_chunk",
    "DecodedChunk",
    "compress",
    "read_summary",
    "read_message_index",
    "opcode_name",
]

MAGIC = b"\x89MCAP0\r\n"
RECORD_HEADER_SIZE = 9  # opcode (1) + length (8)
_RECORD_HEAD = struct.Struct("<BQ")
FOOTER_RECORD_SIZE = RECORD_HEADER_SIZE + 8 + 8 + 4
#: Topics of the companion channels that carry per-message attachments.
ATTACHMENT_TOPIC_PREFIX = "softtwin.attachment/"
MANIFEST_SUFFIX = ".session.json"
ACTIVE_SUFFIX = ".active"

_KNOWN_OPCODES = {int(op) for op in Opcode}


class RecordingError(Exception):
    """A recording the tools cannot use; the message says what is wrong, for a person."""


class OutputExistsError(RecordingError, FileExistsError):
    """The output file of a tool already exists (the tools never overwrite)."""


class CorruptRecord(ValueError):
    """A record (or chunk) whose bytes do not parse; the message says why."""


def opcode_name(opcode: int) -> str:
    try:
        return Opcode(opcode).name.title().replace("_", "")
    except ValueError:
        return f"opcode 0x{opcode:02x}"


# --------------------------------------------------------------------------- sessions


def _load_manifest(path: Path) -> list[Path]:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except OSError as e:
        raise RecordingError(f"{path}: cannot read the session manifest ({e.strerror or e})") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise RecordingError(f"{path}: not a valid session manifest (bad JSON: {e})") from None
    files = doc.get("files") if isinstance(doc, dict) else None
    if not isinstance(files, list) or not all(isinstance(f, str) for f in files):
        raise RecordingError(f"{path}: not a valid session manifest (no list of file names under 'files')")
    if not files:
        raise RecordingError(f"{path}: the session manifest lists no files")
    out: list[Path] = []
    for name in files:
        p = path.parent / name
        if p.is_file():
            out.append(p)
            continue
        active = p.with_name(p.name + ACTIVE_SUFFIX)
        if active.is_file():  # an unfinished session: the last file is still .active
            out.append(active)
            continue
        raise RecordingError(f"{path}: the session manifest lists {name}, which does not exist in {path.parent}")
    return out


def session_files(path: str | Path) -> list[Path]:
    """The files of one recording, in timeline order.

    - a single MCAP file (``.mcap``, ``.mcap.active`` or any other name): ``[path]``;
    - a split-session manifest ``NAME.session.json``: the files it lists (relative to the
      manifest's folder); a listed ``X.mcap`` that is missing but has an ``X.mcap.active``
      twin (an unfinished session) resolves to the ``.active`` file;
    - a folder: the files of its single manifest; without a manifest, every ``*.mcap`` file
      plus every ``*.mcap.active`` that has no finished twin, sorted by name (the split
      suffix ``-0000``, ``-0001``, ... sorts in order).

    Raises :class:`RecordingError` for a missing path, a bad manifest, a folder with several
    manifests or without any recording.
    """
    p = Path(path)
    if p.is_dir():
        manifests = sorted(p.glob("*" + MANIFEST_SUFFIX))
        if len(manifests) == 1:
            return _load_manifest(manifests[0])
        if len(manifests) > 1:
            names = ", ".join(m.name for m in manifests)
            raise RecordingError(f"{p}: the folder holds {len(manifests)} session manifests ({names}); name one of them")
        finished = {f.name for f in p.glob("*.mcap") if f.is_file()}
        files = [p / n for n in finished]
        for f in p.glob("*.mcap" + ACTIVE_SUFFIX):
            if f.is_file() and f.name[: -len(ACTIVE_SUFFIX)] not in finished:
                files.append(f)
        if not files:
            raise RecordingError(f"{p}: the folder holds no .mcap file and no session manifest")
        return sorted(files, key=lambda f: f.name)
    if p.name.endswith(MANIFEST_SUFFIX):
        if not p.exists():
            raise RecordingError(f"{p}: no such session manifest")
        return _load_manifest(p)
    if not p.exists():
        raise RecordingError(f"{p}: no such file or folder")
    if not p.is_file():
        raise RecordingError(f"{p}: not a regular file")
    return [p]


# --------------------------------------------------------------------------- opening


def _describe_start(data: bytes) -> str:
    if not data:
        return "it is empty"
    if data.startswith(MAGIC[:5]) and data[5:6] != b"0":
        return f"it is MCAP version {data[5:6]!r}, not the supported version 0"
    head = data[:16]
    try:
        text = head.decode("utf-8")
        if text.isprintable() or all(c.isprintable() or c in "\r\n\t" for c in text):
            return f"it starts with the text {text[:16]!r} instead of the MCAP magic"
    except UnicodeDecodeError:
        pass
    return f"it starts with bytes {head[:8].hex(' ')} instead of the MCAP magic {MAGIC.hex(' ')}"


def open_mcap(path: str | Path) -> tuple[BinaryIO, int]:
    """Open an MCAP file for reading: ``(file positioned after the magic, size in bytes)``.

    Raises :class:`RecordingError` if the file is missing, unreadable, empty, too short or
    does not start with the MCAP magic.
    """
    p = Path(path)
    try:
        f = open(p, "rb")
    except FileNotFoundError:
        raise RecordingError(f"{p}: no such file") from None
    except IsADirectoryError:
        raise RecordingError(f"{p}: is a folder, not an MCAP file") from None
    except OSError as e:
        raise RecordingError(f"{p}: cannot open ({e.strerror or e})") from None
    try:
        size = f.seek(0, io.SEEK_END)
        f.seek(0)
        start = f.read(len(MAGIC))
    except OSError as e:
        f.close()
        raise RecordingError(f"{p}: cannot read ({e.strerror or e})") from None
    if start != MAGIC:
        f.close()
        if len(start) < len(MAGIC) and MAGIC.startswith(start) and start:
            raise RecordingError(f"{p}: not an MCAP file: only {size} bytes, shorter than the MCAP magic")
        raise RecordingError(f"{p}: not an MCAP file: {_describe_start(start)}")
    return f, size


# --------------------------------------------------------------------------- parsing


class _StrictBytes(io.BytesIO):
    """A BytesIO whose short reads raise, so a record claiming more bytes than it holds fails."""

    def read(self, n: int | None = -1) -> bytes:  # type: ignore[override]
        if n is None or n < 0:
            raise CorruptRecord("negative field length")
        data = super().read(n)
        if len(data) != n:
            raise CorruptRecord(f"field of {n} bytes runs past the end of the record")
        return data


def _stream(body: bytes) -> ReadDataStream:
    return ReadDataStream(_StrictBytes(body))


def _read_attachment(body: bytes) -> Attachment:
    s = _stream(body)
    log_time = s.read8()
    create_time = s.read8()
    name = s.read_prefixed_string()
    media_type = s.read_prefixed_string()
    data = s.read(s.read8())
    crc_end = s.count
    crc = s.read4()
    if crc != 0 and crc != zlib.crc32(body[:crc_end]):
        raise CorruptRecord(f"attachment {name!r}: CRC mismatch")
    return Attachment(create_time=create_time, log_time=log_time, name=name, media_type=media_type, data=data)


_READERS = {
    Opcode.HEADER: Header.read,
    Opcode.FOOTER: Footer.read,
    Opcode.SCHEMA: Schema.read,
    Opcode.CHANNEL: Channel.read,
    Opcode.MESSAGE_INDEX: MessageIndex.read,
    Opcode.CHUNK_INDEX: ChunkIndex.read,
    Opcode.ATTACHMENT_INDEX: AttachmentIndex.read,
    Opcode.STATISTICS: Statistics.read,
    Opcode.METADATA: Metadata.read,
    Opcode.METADATA_INDEX: MetadataIndex.read,
    Opcode.SUMMARY_OFFSET: SummaryOffset.read,
    Opcode.DATA_END: DataEnd.read,
}


def parse_record(opcode: int, body: bytes):
    """Parse the body of one record; ``None`` for an unknown (private or future) opcode.

    Raises :class:`CorruptRecord` if the bytes do not form a valid record of that type.
    """
    try:
        if opcode == Opcode.CHUNK:
            return parse_chunk(body)
        if opcode == Opcode.MESSAGE:
            if len(body) < 22:
                raise CorruptRecord(f"message record of {len(body)} bytes, shorter than its fixed fields")
            return Message.read(_stream(body), len(body))
        if opcode == Opcode.ATTACHMENT:
            return _read_attachment(body)
        reader = _READERS.get(opcode)
        if reader is None:
            return None
        return reader(_stream(body))
    except CorruptRecord:
        raise
    except Exception as e:  # struct, unicode, EndOfFile, ...: any failure of a corrupt record
        raise CorruptRecord(f"{opcode_name(opcode)} record does not parse ({type(e).__name__}: {e})") from None


def parse_chunk(body: bytes) -> Chunk:
    """Parse a Chunk record body strictly (the compressed data is not touched)."""
    try:
        start, end, usize, crc, clen = struct.unpack_from("<QQQII", body, 0)
        pos = 32
        compression = body[pos : pos + clen].decode("utf-8")
        if len(compression.encode()) != clen:
            raise CorruptRecord("chunk compression name runs past the record")
        pos += clen
        (rlen,) = struct.unpack_from("<Q", body, pos)
        pos += 8
        if pos + rlen > len(body):
            raise CorruptRecord(f"chunk data of {rlen} bytes runs past the end of the record")
        data = body[pos : pos + rlen]
    except CorruptRecord:
        raise
    except Exception as e:
        raise CorruptRecord(f"Chunk record does not parse ({type(e).__name__}: {e})") from None
    return Chunk(
        message_start_time=start,
        message_end_time=end,
        uncompressed_size=usize,
        uncompressed_crc=crc,
        compression=compression,
        data=data,
    )


_STRICT_ALLOC_LIMIT = 256 << 20


def _zstd_decompress(chunk: Chunk) -> tuple[bytes, bool]:
    try:
        import zstandard
    except ImportError:
        raise CorruptRecord("zstd chunk but the zstandard package is not installed") from None
    usize = chunk.uncompressed_size
    try:
        declared = zstandard.frame_content_size(chunk.data)
    except zstandard.ZstdError:
        declared = -2
    if declared == usize or (declared == -1 and usize <= _STRICT_ALLOC_LIMIT):
        # What the ordinary readers do (bounded by the declared size): normally one pass.
        try:
            data = zstandard.decompress(chunk.data, max_output_size=max(usize, 1))
            if len(data) == usize:
                return data, True
        except zstandard.ZstdError:
            pass
    # Streaming, bounded by the chunk's declared size, so a corrupt frame header cannot make
    # us allocate gigabytes. If this works where the readers' way failed, the content may
    # still be intact (the CRC decides) but the chunk must be re-encoded.
    limit = usize + 1
    reader = zstandard.ZstdDecompressor().stream_reader(io.BytesIO(chunk.data), read_across_frames=True)
    parts, total = [], 0
    while total < limit:
        part = reader.read(min(limit - total, 1 << 20))
        if not part:
            break
        parts.append(part)
        total += len(part)
    return b"".join(parts), False


def _decompress(chunk: Chunk) -> tuple[bytes, bool]:
    """(uncompressed bytes, whether ordinary readers decode the compressed data as is)."""
    if chunk.compression == "":
        return chunk.data, True
    if chunk.compression == "zstd":
        return _zstd_decompress(chunk)
    if chunk.compression == "lz4":
        try:
            import lz4.frame
        except ImportError:
            raise CorruptRecord("lz4 chunk but the lz4 package is not installed") from None
        return lz4.frame.decompress(chunk.data), True
    raise CorruptRecord(f"unsupported chunk compression {chunk.compression!r}")


def compress(data: bytes, compression: str) -> bytes:
    """Compress chunk data the way the mcap writer does."""
    if compression == "":
        return data
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdCompressor().compress(data)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.compress(data)
    raise ValueError(f"unsupported chunk compression {compression!r}")


class MessageHead(NamedTuple):
    """The fixed fields of a Message record inside a chunk (the payload is not copied)."""

    channel_id: int
    sequence: int
    log_time: int
    publish_time: int


_MESSAGE_HEAD = struct.Struct("<HIQQ")


@dataclass
class DecodedChunk:
    #: ``(offset in the uncompressed data, record)`` for every Schema, Channel and Message
    records: list[tuple[int, Schema | Channel | MessageHead]]
    #: the uncompressed data
    data: bytes
    #: ordinary readers decompress the chunk as it is (else it must be re-encoded)
    canonical: bool


def decode_chunk(chunk: Chunk) -> DecodedChunk:
    """Decompress a chunk, check its size and CRC, and parse its records.

    Messages come as :class:`MessageHead`; other record types inside a chunk are skipped,
    as the spec says. Raises :class:`CorruptRecord` on any failure (decompression, size,
    CRC, record framing).
    """
    try:
        data, canonical = _decompress(chunk)
    except CorruptRecord:
        raise
    except Exception as e:  # zstd.ZstdError, lz4 RuntimeError, MemoryError on a corrupt size
        raise CorruptRecord(f"{chunk.compression} chunk does not decompress ({type(e).__name__}: {e})") from None
    if len(data) != chunk.uncompressed_size:
        raise CorruptRecord(f"chunk decompresses to {len(data)} bytes, its header says {chunk.uncompressed_size}")
    if chunk.uncompressed_crc != 0:
        crc = zlib.crc32(data)
        if crc != chunk.uncompressed_crc:
            raise CorruptRecord(f"chunk CRC mismatch (expected {chunk.uncompressed_crc:08x}, got {crc:08x})")
    out: list[tuple[int, Schema | Channel | MessageHead]] = []
    append = out.append
    pos, n = 0, len(data)
    unpack_head = _RECORD_HEAD.unpack_from
    unpack_msg = _MESSAGE_HEAD.unpack_from
    while pos < n:
        if n - pos < RECORD_HEADER_SIZE:
            raise CorruptRecord(f"chunk ends inside a record header at offset {pos}")
        opcode, length = unpack_head(data, pos)
        body_start = pos + RECORD_HEADER_SIZE
        if length > n - body_start:
            raise CorruptRecord(f"record at offset {pos} of the chunk runs past its end")
        if opcode == Opcode.MESSAGE:
            if length < _MESSAGE_HEAD.size:
                raise CorruptRecord(f"message record at offset {pos} of the chunk is too short")
            append((pos, MessageHead._make(unpack_msg(data, body_start))))
        elif opcode == Opcode.SCHEMA or opcode == Opcode.CHANNEL:
            append((pos, parse_record(opcode, data[body_start : body_start + length])))
        pos = body_start + length
    return DecodedChunk(out, data, canonical)


# --------------------------------------------------------------------------- scanning


class RawRecord(NamedTuple):
    """One top-level record: its offset in the file, opcode and body bytes."""

    offset: int
    opcode: int
    body: bytes

    @property
    def size(self) -> int:
        return RECORD_HEADER_SIZE + len(self.body)

    def raw(self) -> bytes:
        return struct.pack("<BQ", self.opcode, len(self.body)) + self.body


class RecordScanner:
    """Iterate over the top-level records of an MCAP file, stopping cleanly.

    The scanner checks only the framing: each record header must have a known opcode (or a
    private one, ``0x80``-``0xff``) and a length that fits in the rest of the file. It stops
    at the end of the file, at the Footer (checking the closing magic) or at the first
    implausible header, and then sets :attr:`stop_offset` (bytes of the file that could be
    framed), :attr:`stop_reason` (for a person) and :attr:`complete` (footer and closing
    magic present). Parsing a body, and deciding what to do with a corrupt one, is the
    caller's business: as long as the framing holds, the next record is still readable.
    """

    def __init__(self, f: BinaryIO, size: int, start: int = len(MAGIC)):
        self._f = f
        self.size = size
        self.start = start
        self.stop_offset = start
        self.stop_reason = ""
        self.complete = False
        self.footer: Footer | None = None

    def __iter__(self) -> Iterator[RawRecord]:
        f, size = self._f, self.size
        pos = self.start
        f.seek(pos)
        while True:
            self.stop_offset = pos
            left = size - pos
            if left == 0:
                self.stop_reason = "end of file without a footer (the writer did not finish the file)"
                return
            if left < RECORD_HEADER_SIZE:
                self.stop_reason = f"truncated record header at offset {pos} ({left} bytes left)"
                return
            head = f.read(RECORD_HEADER_SIZE)
            if len(head) != RECORD_HEADER_SIZE:
                self.stop_reason = f"read error at offset {pos}"
                return
            opcode, length = struct.unpack("<BQ", head)
            if opcode not in _KNOWN_OPCODES and opcode < 0x80:
                self.stop_reason = f"invalid record opcode 0x{opcode:02x} at offset {pos} (corrupt data)"
                return
            avail = left - RECORD_HEADER_SIZE
            if length > avail:
                self.stop_reason = (
                    f"truncated {opcode_name(opcode)} record at offset {pos} "
                    f"(needs {length} bytes, {avail} left)"
                )
                return
            body = f.read(length)
            if len(body) != length:
                self.stop_reason = f"read error at offset {pos}"
                return
            yield RawRecord(pos, opcode, body)
            pos += RECORD_HEADER_SIZE + length
            if opcode == Opcode.FOOTER:
                self.stop_offset = pos
                tail = f.read(len(MAGIC))
                if tail == MAGIC:
                    self.stop_offset = pos + len(MAGIC)
                    self.complete = True
                    self.stop_reason = "complete (footer and closing magic present)"
                    try:
                        self.footer = parse_record(Opcode.FOOTER, body)
                    except CorruptRecord:
                        pass
                else:
                    self.stop_reason = f"footer at offset {pos - RECORD_HEADER_SIZE - length} without the closing magic"
                return


# --------------------------------------------------------------------------- summary


@dataclass
class SummaryResult:
    summary: Summary | None
    footer: Footer | None
    #: the file ends with a valid footer and the closing magic
    finalized: bool
    #: why there is no usable summary ("" when there is one)
    reason: str


def read_summary(f: BinaryIO, size: int) -> SummaryResult:
    """Read the footer and the summary section; never raises for a bad file."""
    min_size = len(MAGIC) + FOOTER_RECORD_SIZE + len(MAGIC)
    if size < min_size:
        return SummaryResult(None, None, False, "no footer (file too short)")
    try:
        f.seek(size - FOOTER_RECORD_SIZE - len(MAGIC))
        tail = f.read(FOOTER_RECORD_SIZE + len(MAGIC))
    except OSError as e:
        return SummaryResult(None, None, False, f"cannot read the footer ({e})")
    if tail[-len(MAGIC) :] != MAGIC:
        return SummaryResult(None, None, False, "no footer (the file does not end with the MCAP magic)")
    opcode, length = struct.unpack_from("<BQ", tail, 0)
    if opcode != Opcode.FOOTER or length != FOOTER_RECORD_SIZE - RECORD_HEADER_SIZE:
        return SummaryResult(None, None, False, "no footer before the closing magic")
    summary_start, summary_offset_start, summary_crc = struct.unpack_from("<QQI", tail, RECORD_HEADER_SIZE)
    footer = Footer(summary_start=summary_start, summary_offset_start=summary_offset_start, summary_crc=summary_crc)
    footer_pos = size - FOOTER_RECORD_SIZE - len(MAGIC)
    if summary_start == 0:
        return SummaryResult(None, footer, True, "the file has no summary section")
    if not len(MAGIC) <= summary_start <= footer_pos:
        return SummaryResult(None, footer, True, f"the footer points to a summary at an impossible offset {summary_start}")
    f.seek(summary_start)
    data = f.read(footer_pos - summary_start)
    if summary_crc != 0:
        crc = zlib.crc32(data)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, summary_offset_start), crc)
        if crc != summary_crc:
            return SummaryResult(None, footer, True, "the summary section fails its CRC")
    summary = Summary()
    pos = 0
    try:
        while pos < len(data):
            if len(data) - pos < RECORD_HEADER_SIZE:
                raise CorruptRecord("summary ends inside a record header")
            opcode, length = struct.unpack_from("<BQ", data, pos)
            body = data[pos + RECORD_HEADER_SIZE : pos + RECORD_HEADER_SIZE + length]
            if len(body) != length:
                raise CorruptRecord("summary record runs past the footer")
            rec = parse_record(opcode, body)
            if isinstance(rec, Statistics):
                summary.statistics = rec
            elif isinstance(rec, Schema):
                summary.schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                summary.channels[rec.id] = rec
            elif isinstance(rec, ChunkIndex):
                summary.chunk_indexes.append(rec)
            elif isinstance(rec, AttachmentIndex):
                summary.attachment_indexes.append(rec)
            elif isinstance(rec, MetadataIndex):
                summary.metadata_indexes.append(rec)
            pos += RECORD_HEADER_SIZE + length
    except CorruptRecord as e:
        return SummaryResult(None, footer, True, f"the summary section is corrupt ({e})")
    return SummaryResult(summary, footer, True, "")


def read_record_at(f: BinaryIO, offset: int, size: int, expected: int):
    """Read and parse the record of opcode ``expected`` at ``offset``; CorruptRecord if not."""
    if offset < len(MAGIC) or offset + RECORD_HEADER_SIZE > size:
        raise CorruptRecord(f"record offset {offset} outside the file")
    f.seek(offset)
    opcode, length = struct.unpack("<BQ", f.read(RECORD_HEADER_SIZE))
    if opcode != expected:
        raise CorruptRecord(f"expected a {opcode_name(expected)} record at offset {offset}, found {opcode_name(opcode)}")
    if offset + RECORD_HEADER_SIZE + length > size:
        raise CorruptRecord(f"record at offset {offset} runs past the end of the file")
    return parse_record(opcode, f.read(length))


def read_message_index(f: BinaryIO, offset: int, size: int) -> MessageIndex:
    return read_record_at(f, offset, size, Opcode.MESSAGE_INDEX)
