"""`softtwin recover`: a finalized, indexed copy of a truncated or `.active` recording."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from softtwin.mcapio.records import RecordingError
from softtwin.mcapio.recover import recover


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
