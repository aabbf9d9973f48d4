"""The `softtwin` command: one CLI, a sub-command per job, `--help` on each."""

from __future__ import annotations

import argparse
import sys

from softtwin.cli import common


def build_parser() -> argparse.ArgumentParser:
    from softtwin.cli import bench, record, replay
    from softtwin.tools import info, recover

    parser = argparse.ArgumentParser(prog="softtwin", description=__doc__ and
                                     "Live, recordable and replayable 3D twins of sensorized soft robots.")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    commands = (
        ("record", record, "record Zenoh keys to MCAP (crash-safe, split, remote control)"),
        ("replay", replay, "put a recording back on the bus (rate, seek, loop, remote control)"),
        ("info", info, "channels, counts, rates, duration, metadata and drops of a recording"),
        ("recover", recover, "finalize a truncated or .active recording into an indexed copy"),
        ("bench", bench, "benchmarks with figures (record, codec)"),
    )
    for name, module, help_text in commands:
        p = sub.add_parser(name, help=help_text, description=help_text)
        module.add_arguments(p)
        p.set_defaults(run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    common.setup_logging(args.verbose)
    try:
        return args.run(args)
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        return 0


if __name__ == "__main__":
    sys.exit(main())
