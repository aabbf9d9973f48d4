"""Zenoh sessions built from the flags every softtwin command shares.

Default: an embedded peer that listens on an ephemeral loopback port and
scouts by multicast on the loopback interface, so two softtwin commands in
two terminals find each other with no flags and nothing listens beyond this
machine. Measured here: multicast scouting on `lo` works between processes
(see README, "Finding each other"). Tests turn multicast off and connect to
explicit free ports.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path

import zenoh

MODES = ("peer", "client", "router")
DEFAULT_LISTEN = ("tcp/127.0.0.1:0",)
_ENDPOINT_PROTOCOLS = ("tcp/", "udp/", "tls/", "quic/", "unixsock-stream/", "ws/")


class BusConfigError(ValueError):
    """Flags or a config file that cannot make a valid Zenoh session."""


@dataclass(frozen=True)
class BusConfig:
    """How this process joins the Zenoh network."""

    mode: str = "peer"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] | None = None  # None: mode default (loopback ephemeral for a peer)
    multicast: bool = True
    multicast_interface: str = "lo"
    zenoh_config: Path | None = None

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise BusConfigError(f"--mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        for endpoint in (*self.connect, *(self.listen or ())):
            if not endpoint.startswith(_ENDPOINT_PROTOCOLS):
                raise BusConfigError(
                    f"endpoint {endpoint!r} has no protocol; write it like tcp/127.0.0.1:7447")
        if self.mode == "client" and not self.connect and not self.multicast:
            raise BusConfigError("a client needs --connect ENDPOINT (or multicast scouting to find a router)")

    def to_zenoh(self) -> zenoh.Config:
        """The zenoh.Config: a config file first (if given), then the flags on top."""
        if self.zenoh_config is not None:
            try:
                conf = zenoh.Config.from_file(str(self.zenoh_config))
            except Exception as exc:  # zenoh raises a bare ZError with the parser message
                raise BusConfigError(f"cannot load Zenoh config {self.zenoh_config}: {exc}") from None
        else:
            conf = zenoh.Config()
        listen = self.listen if self.listen is not None else (DEFAULT_LISTEN if self.mode == "peer" else ())
        _insert(conf, "mode", self.mode)
        if self.connect:
            _insert(conf, "connect/endpoints", list(self.connect))
        if listen:
            _insert(conf, "listen/endpoints", list(listen))
        _insert(conf, "scouting/multicast/enabled", self.multicast)
        if self.multicast:
            _insert(conf, "scouting/multicast/interface", self.multicast_interface)
        else:
            _insert(conf, "scouting/gossip/enabled", False)
        _insert(conf, "timestamping/enabled", True)
        return conf


def _insert(conf: zenoh.Config, key: str, value: object) -> None:
    try:
        conf.insert_json5(key, json.dumps(value))
    except Exception as exc:
        raise BusConfigError(f"invalid Zenoh setting {key}={value!r}: {exc}") from None


def open_session(config: BusConfig) -> zenoh.Session:
    try:
        return zenoh.open(config.to_zenoh())
    except BusConfigError:
        raise
    except Exception as exc:
        raise BusConfigError(f"cannot open a Zenoh session ({config.mode}): {exc}") from None


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags every command that touches the bus takes."""
    group = parser.add_argument_group("Zenoh bus")
    group.add_argument("--mode", choices=MODES, default="peer", help="Zenoh mode (default: peer)")
    group.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                       help="endpoint to connect to, e.g. tcp/192.168.1.10:7447 (repeatable)")
    group.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                       help="endpoint to listen on (repeatable; default for a peer: tcp/127.0.0.1:0)")
    group.add_argument("--no-multicast", action="store_true",
                       help="turn multicast scouting off (then use --connect/--listen)")
    group.add_argument("--multicast-interface", default="lo",
                       help="interface for multicast scouting (default: lo, this machine only; 'auto' for the LAN)")
    group.add_argument("--zenoh-config", type=Path, default=None, metavar="FILE",
                       help="a Zenoh JSON5 config file; the flags above override it")


def bus_config_from_args(args: argparse.Namespace) -> BusConfig:
    return BusConfig(
        mode=args.mode,
        connect=tuple(args.connect),
        listen=tuple(args.listen) if args.listen is not None else None,
        multicast=not args.no_multicast,
        multicast_interface=args.multicast_interface,
        zenoh_config=args.zenoh_config,
    )
