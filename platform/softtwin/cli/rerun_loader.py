"""`rerun-loader-softtwin FILE [--recording-id ID] [Rerun's other loader flags]`: see `softtwin.view.loader`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="rerun-loader-softtwin",
        description="Rerun external data loader: a softtwin MCAP recording as Rerun data on stdout, with the "
        "softtwin blueprint; exit code 66 (not mine) for any other file. Rerun runs it by itself for "
        "`rerun FILE.mcap`, File > Open and drag and drop when it is on PATH.")
    p.add_argument("path", type=Path, help="the file Rerun was asked to open")
    p.add_argument("--recording-id", help="the recording to log into (Rerun's recommendation)")
    p.add_argument("--application-id", help="ignored: the data goes to the softtwin application (its blueprint)")
    return p


def main(argv: list[str] | None = None) -> int:
    # lazy: loads only when the command runs (keeps the CLI's start light)
    from softtwin.view.loader import LoaderArgs, load

    # Rerun passes more settings (--opened-recording-id, --entity-path-prefix, --static, --time_sequence ...);
    # a recording carries its own times and paths, so those are read past, not refused
    args, _rest = parser().parse_known_args(sys.argv[1:] if argv is None else argv)
    return load(LoaderArgs(path=args.path, recording_id=args.recording_id))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
