"""`softtwin emulate-board`: the 2018 sensor board's firmware on a pseudo-terminal until Ctrl-C."""

from __future__ import annotations

import argparse
import sys

from softtwin.acquisition.emulator import RANDOM_FAULTS, BoardEmulator, Fault
from softtwin.cli.common import fail, serve_until_signal
from softtwin.errors import ConfigError
from softtwin.profiles import ProfileError, load_profile


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--link", metavar="PATH",
                        help="symlink to the pty to create (default: a temporary path, printed)")
    parser.add_argument("--profile", default="bellows-finger", help="robot profile, built-in name or TOML path")
    parser.add_argument("--fault-rate", type=float, default=0.0, metavar="P",
                        help="probability that an answer carries a fault (default 0)")
    parser.add_argument("--faults", default=",".join(f.value for f in RANDOM_FAULTS), metavar="LIST",
                        help="comma-separated fault kinds drawn with --fault-rate: "
                             + ", ".join(f.value for f in Fault))
    parser.add_argument("--seed", type=int, default=0, help="seed of the counts signal and the faults")
    parser.add_argument("--baud-timing", action="store_true", help="pace answers at the profile's baud rate")
    parser.add_argument("--actuator", action="store_true",
                        help="also answer the actuator board's A<angle> and P<pressure> commands")


def _fault(name: str) -> Fault:
    try:
        return Fault(name)
    except ValueError:
        raise ConfigError(f"--faults: unknown fault {name!r}; faults: {', '.join(f.value for f in Fault)}") from None


def run(args: argparse.Namespace) -> int:
    try:
        profile = load_profile(args.profile).require_bellows("softtwin emulate-board (the 2018 board)")
        faults = [_fault(name.strip()) for name in args.faults.split(",") if name.strip()]
        emu = BoardEmulator.from_profile(profile, link=args.link, fault_rate=args.fault_rate, faults=faults,
                                         seed=args.seed, baud_timing=args.baud_timing, actuator=args.actuator)
    except (ProfileError, ConfigError) as exc:
        return fail(str(exc))
    try:
        emu.start()
    except OSError as exc:
        return fail(f"cannot create the pty at {emu.path}: {exc}")
    p = emu.protocol
    serve_until_signal(emu, f"emulating the {profile.name} sensor board on {emu.path} -> {emu.device}: {p.baud} baud, "
                            f"request {p.request.decode()!r}, {p.sensors} lines of "
                            f"{','.join(c.upper() for c in p.channels)}, fault rate {args.fault_rate:g}; "
                            f"max {p.max_frame_rate_hz():.1f} frames/s on real hardware. Ctrl-C stops.")
    faults_txt = ", ".join(f"{f.value}={n}" for f, n in sorted(emu.fault_counts.items(), key=lambda kv: kv[0].value))
    print(f"answered {emu.requests} request(s); faults: {faults_txt or 'none'}", file=sys.stderr)
    return 0
