"""`softtwin router`: a Zenoh router for hosts that meet through it, until SIGINT/SIGTERM.

Prints `router <zid>` and one `listening on <locator>` line per locator on
stdout (flushed, so a script can read the port it got), then a line per node
joining or leaving, and a JSON summary at the end.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from softtwin.bus.router import ROUTER_DEFAULT_LISTEN, Router
from softtwin.bus.session import BusConfig, BusConfigError
from softtwin.cli.common import fail, stop_event_on_signals


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help=f"endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable; default: the config file's, "
                        f"else {ROUTER_DEFAULT_LISTEN[0]})")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="another router to connect to (repeatable)")
    p.add_argument("--zenoh-config", type=Path, default=None, metavar="FILE",
                   help="a Zenoh JSON5 config file (TLS, access control, ...); the flags given override it")
    p.add_argument("--no-multicast", action="store_true", help="turn multicast scouting off")
    p.add_argument("--multicast-interface", default=None,
                   help="interface for multicast scouting (default: the config file's, else lo)")
    p.add_argument("--quiet", action="store_true", help="do not print nodes joining and leaving")


def bus_config(args: argparse.Namespace) -> BusConfig:
    with_file = args.zenoh_config is not None
    listen = tuple(args.listen) if args.listen is not None else (None if with_file else ROUTER_DEFAULT_LISTEN)
    return BusConfig(mode="router", connect=tuple(args.connect), listen=listen,
                     multicast=False if args.no_multicast else (None if with_file else True),
                     multicast_interface=args.multicast_interface or (None if with_file else "lo"),
                     zenoh_config=args.zenoh_config)


def _say(line: str) -> None:
    print(line, flush=True)


def run(args: argparse.Namespace) -> int:
    try:
        router = Router(bus_config(args))
    except BusConfigError as exc:
        return fail(str(exc))
    stop = stop_event_on_signals()
    joined = left = 0
    with router:
        _say(f"router {router.zid}")
        for locator in router.locators():
            _say(f"listening on {locator}")
        while not stop.wait(0.1):
            for event in router.events():
                joined += event.kind == "joined"
                left += event.kind == "left"
                if not args.quiet:
                    _say(event.describe())
    print(json.dumps({"zid": router.zid, "joined": joined, "left": left}), flush=True)
    return 0
