"""``softtwin recover``: a finalized, indexed copy of a truncated or ``.active`` MCAP file.

:func:`recover` reads the source record by record (:class:`~softtwin.tools.mcap_files.RecordScanner`)
and writes a new file with the same header, schemas, channels (ids and metadata kept),
metadata records, attachments and every message of every complete, valid chunk, then a
full summary (schemas, channels, statistics, chunk, attachment and metadata indexes) and
footer. Complete chunks are copied byte for byte, so their compression is kept; messages
found outside chunks are gathered into uncompressed chunks. A chunk that fails to
decompress, fails its CRC or does not parse is skipped and counted; reading goes on while
the record framing holds and stops cleanly at the first truncated or implausible record.

If a skipped chunk held the definition of a schema or channel used later, the definition
is taken from the source's summary when the source has one; otherwise a placeholder is
written (channel topic ``softtwin.recovered/channel-<id>``, no schema) so that the
messages are kept and every reader opens the file.

A metadata record ``softtwin.recovery`` records the source name, the number of messages
recovered, the bytes that could not be read and why reading stopped.

The report is in :mod:`.recover_report`, the definition choices in :mod:`.recover_plan`
and the output writer in :mod:`.recover_writer`; this module reads the source, installs
the output, offers the command line and is the import point.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from mcap.opcode import Opcode
from mcap.records import Metadata
from tqdm import tqdm

from .mcap_files import (
    MAGIC,
    CorruptRecord,
    OutputExistsError,
    RecordingError,
    RecordScanner,
    decode_chunk,
    open_mcap,
    parse_chunk,
    parse_header,
    parse_record,
    read_summary,
)
from .recover_plan import Recovery
from .recover_report import RECOVERY_METADATA, RecoverReport, recovery_metadata
from .recover_writer import IndexedWriter

# Constants that moved with their code, still importable from here.
from .recover_plan import PLACEHOLDER_TOPIC_PREFIX  # noqa: F401
from .recover_writer import LOOSE_CHUNK_SIZE  # noqa: F401

__all__ = ["RecoverReport", "recover", "default_destination", "add_arguments", "run", "RECOVERY_METADATA"]


def default_destination(src: Path) -> Path:
    """``X.mcap.active`` -> ``X.mcap``; ``X.mcap`` -> ``X.recovered.mcap``; else ``NAME.recovered.mcap``."""
    name = src.name
    if name.endswith(".mcap.active"):
        return src.with_name(name[: -len(".active")])
    if name.endswith(".mcap"):
        return src.with_name(name[: -len(".mcap")] + ".recovered.mcap")
    return src.with_name(name + ".recovered.mcap")


def _check_destination(src: Path, dst: Path) -> None:
    try:
        same = src.resolve() == dst.resolve()
    except OSError:
        same = False
    if same:
        raise OutputExistsError(f"{dst}: is the source file itself; pass another output")
    if dst.exists():
        raise OutputExistsError(f"{dst}: already exists; not overwriting it (remove it or pass another output)")
    if not dst.parent.is_dir():
        raise RecordingError(f"{dst.parent}: no such folder for the output")


def _install(tmp: Path, dst: Path) -> None:
    """Move the finished temporary file to ``dst`` without ever overwriting."""
    try:
        os.link(tmp, dst)
    except FileExistsError:
        raise OutputExistsError(f"{dst}: appeared while recovering; not overwriting it") from None
    except OSError:  # no hard links on this file system
        if dst.exists():
            raise OutputExistsError(f"{dst}: appeared while recovering; not overwriting it") from None
        os.replace(tmp, dst)
        return
    tmp.unlink()


def recover(src: str | Path, dst: str | Path | None = None, progress: bool = False) -> RecoverReport:
    """Write a finalized, indexed copy of ``src`` (truncated, ``.active`` or complete).

    ``dst`` defaults to :func:`default_destination` (``X.mcap.active`` -> ``X.mcap``,
    ``X.mcap`` -> ``X.recovered.mcap``); an existing ``dst`` is never overwritten
    (:class:`OutputExistsError`). ``progress`` shows a tqdm bar over the source bytes on
    stderr. Raises :class:`RecordingError` if ``src`` is not MCAP or holds no complete
    header record (nothing to recover).
    """
    src = Path(src)
    dst = default_destination(src) if dst is None else Path(dst)
    _check_destination(src, dst)
    f, size = open_mcap(src)
    with f:
        scanner = RecordScanner(f, size)
        records = iter(scanner)
        first = next(records, None)
        if first is None:
            if size == len(MAGIC):
                raise RecordingError(f"{src}: holds only the MCAP magic, no records: nothing to recover")
            raise RecordingError(f"{src}: nothing to recover: {scanner.stop_reason}")
        header = parse_header(first, src)

        # Definitions lost in a corrupt chunk can come back from the source's summary.
        found = read_summary(f, size)
        fb_schemas = dict(found.summary.schemas) if found.summary else {}
        fb_channels = dict(found.summary.channels) if found.summary else {}
        f.seek(first.offset + first.size)

        report = RecoverReport(
            src=src, dst=dst, messages=0, channels=0, chunks_ok=0, chunks_bad=0,
            bytes_read=0, bytes_total=size, stop_reason="",
        )
        tmp = dst.with_name(f".{dst.name}.{os.getpid()}.tmp")
        ok = False
        try:
            with open(tmp, "wb") as out, tqdm(
                total=size, unit="B", unit_scale=True, unit_divisor=1024, desc=f"recover {src.name}",
                disable=not progress, file=sys.stderr, leave=False, mininterval=0.25, dynamic_ncols=True,
            ) as bar:
                writer = IndexedWriter(out)
                writer.start(header)
                rec_state = Recovery(writer, fb_schemas, fb_channels, report)
                done = first.offset + first.size
                bar.update(done)
                shown = done
                in_summary = False
                for raw in records:
                    done = raw.offset + raw.size
                    if done - shown >= (1 << 20):
                        bar.update(done - shown)
                        shown = done
                    if in_summary:
                        continue  # the old summary is rebuilt, only its framing is checked
                    op = raw.opcode
                    if op == Opcode.DATA_END:
                        in_summary = True
                        continue
                    if op >= 0x80:
                        writer.add_raw(raw)
                        continue
                    try:
                        if op == Opcode.CHUNK:
                            chunk = parse_chunk(raw.body)
                            decoded = decode_chunk(chunk)
                            rec_state.chunk(raw, chunk, decoded)
                            report.chunks_ok += 1
                            continue
                        rec = parse_record(op, raw.body)
                    except CorruptRecord as e:
                        if op == Opcode.CHUNK:
                            report.chunks_bad += 1
                        else:
                            report.records_skipped += 1
                        report.bytes_skipped += raw.size
                        report.problems.append(f"offset {raw.offset}: {e}")
                        continue
                    if op == Opcode.HEADER:
                        report.records_skipped += 1
                        report.problems.append(f"offset {raw.offset}: a second Header record, skipped")
                        continue
                    rec_state.top_level(rec)
                bar.update(scanner.stop_offset - shown)

                report.bytes_read = scanner.stop_offset
                report.source_complete = scanner.complete
                report.stop_reason = scanner.stop_reason
                if scanner.complete and not in_summary:
                    report.stop_reason = "complete (footer and closing magic present, but no DataEnd record)"
                writer.flush_loose()
                report.messages = writer.message_count
                report.channels = len(writer.channels)
                report.schemas = len(writer.schemas)
                report.metadata = len(writer.metadata_indexes)
                report.attachments = len(writer.attachment_indexes)
                report.chunks_reencoded = writer.reencoded
                writer.add_metadata(Metadata(name=RECOVERY_METADATA, metadata=recovery_metadata(report)))
                writer.finish()
                out.flush()
                os.fsync(out.fileno())
            _install(tmp, dst)
            ok = True
        finally:
            if not ok:
                try:
                    tmp.unlink()
                except FileNotFoundError:
                    pass
    return report


# --------------------------------------------------------------------------- CLI


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``softtwin recover FILE... [-o OUT] [-q]``."""
    parser.description = (
        "Write a finalized, indexed copy of a truncated or .active MCAP recording: every complete "
        "chunk, the schemas, channels, metadata and attachments, plus a 'softtwin.recovery' metadata "
        "record. X.mcap.active becomes X.mcap, X.mcap becomes X.recovered.mcap; never overwrites."
    )
    parser.add_argument("files", nargs="+", type=Path, metavar="FILE", help="MCAP file(s) to recover")
    parser.add_argument("-o", "--output", type=Path, default=None, metavar="OUT",
                        help="output file (only with a single FILE)")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress bar, no summary line")


def run(args: argparse.Namespace) -> int:
    files: list[Path] = list(args.files)
    output = getattr(args, "output", None)
    quiet = getattr(args, "quiet", False)
    if output is not None and len(files) > 1:
        print("softtwin recover: error: -o/--output needs a single FILE", file=sys.stderr)
        return 2
    status = 0
    for src in files:
        try:
            report = recover(src, output, progress=not quiet and sys.stderr.isatty())
        except RecordingError as e:
            print(f"softtwin recover: error: {e}", file=sys.stderr)
            status = 2
            continue
        except OSError as e:
            print(f"softtwin recover: error: {src}: {e.strerror or e}", file=sys.stderr)
            status = 2
            continue
        if not quiet:
            print(report.summary_line())
            for p in report.problems[:10]:
                print(f"  skipped at {p}")
            if len(report.problems) > 10:
                print(f"  ... and {len(report.problems) - 10} more")
    return status
