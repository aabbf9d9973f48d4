"""`softtwin emulate-station`: the pressure station's firmware on a pseudo-terminal until Ctrl-C."""

from __future__ import annotations

import argparse
import sys

from softtwin.cli.common import fail, serve_until_signal
from softtwin.errors import ConfigError
from softtwin.station import protocol as proto
from softtwin.station.firmware import Fault, FirmwareConfig, StationEmulator, StationFirmware
from softtwin.station.plant import PlantConfig


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--link", metavar="PATH", help="symlink to the pty (default: a temporary path, printed)")
    parser.add_argument("--fault-rate", type=float, default=0.0, metavar="P",
                        help="probability that an answer carries a fault (default 0): "
                             + ", ".join(f.value for f in Fault))
    parser.add_argument("--seed", type=int, default=0, help="seed of the plant and the faults")


def run(args: argparse.Namespace) -> int:
    try:
        emu = StationEmulator(StationFirmware(FirmwareConfig(plant=PlantConfig(seed=args.seed))), link=args.link,
                              fault_rate=args.fault_rate, seed=args.seed)
        emu.start()
    except (ConfigError, OSError) as exc:
        return fail(str(exc))
    serve_until_signal(emu, f"emulating the pressure station on {emu.path} -> {emu.device} "
                            f"({proto.DEFAULT_BAUD} baud); Ctrl-C stops.")
    print(f"answered {emu.requests} line(s)", file=sys.stderr)
    return 0
