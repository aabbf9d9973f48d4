"""Zenoh sessions built from the flags every softtwin command shares.

Default: an embedded peer that listens on an ephemeral loopback port and
scouts by multicast on the loopback interface, so two softtwin commands in
two terminals find each other with no flags and nothing listens beyond this
machine. Measured here: multicast scouting on `lo` works between processes
(see docs/distributed.md, "Finding each other"). Tests turn multicast off and connect to
explicit free ports.

With `--zenoh-config FILE` the file is the base (zenoh's own defaults fill what
it leaves out) and only the flags given on the command line override it.
"""

from __future__ import annotations

import argparse
import json
import os
from dataclasses import dataclass
from pathlib import Path

import zenoh

from softtwin.bus.config_file import ZenohConfigFileError, load_zenoh_config, plain

MODES = ("peer", "client", "router")
DEFAULT_LISTEN = ("tcp/127.0.0.1:0",)
HLC_MAX_DELTA_MS = "10000"  # accept source clocks up to 10 s ahead (measured: tests/e2e/test_faults_clock_offset.py)
_ENDPOINT_PROTOCOLS = ("tcp/", "udp/", "tls/", "quic/", "unixsock-stream/", "ws/")


class BusConfigError(ValueError):
    """Flags or a config file that cannot make a valid Zenoh session."""


@dataclass(frozen=True)
class BusConfig:
    """How this process joins the Zenoh network."""

    mode: str | None = "peer"  # None: the config file's mode (peer without one)
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] | None = None  # None: mode default (loopback ephemeral for a peer)
    multicast: bool | None = True  # None: as the config file says
    multicast_interface: str | None = "lo"  # None: as the config file says
    zenoh_config: Path | None = None

    def __post_init__(self) -> None:
        if self.mode is None and self.zenoh_config is None:
            object.__setattr__(self, "mode", "peer")
        if self.mode is not None and self.mode not in MODES:
            raise BusConfigError(f"--mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        for endpoint in (*self.connect, *(self.listen or ())):
            if not endpoint.startswith(_ENDPOINT_PROTOCOLS):
                raise BusConfigError(
                    f"endpoint {endpoint!r} has no protocol; write it like tcp/127.0.0.1:7447")
        if self.mode == "client" and not self.connect and self.multicast is False and self.zenoh_config is None:
            raise BusConfigError("a client needs --connect ENDPOINT (or multicast scouting to find a router)")

    def to_zenoh(self) -> zenoh.Config:
        """The zenoh.Config: a config file first (if given), then the flags on top."""
        if self.zenoh_config is not None:
            try:
                conf = load_zenoh_config(self.zenoh_config)
            except ZenohConfigFileError as exc:
                raise BusConfigError(f"cannot load Zenoh config {exc}") from None
        else:
            conf = zenoh.Config()
        mode = self.effective_mode(conf)
        listen = self.listen
        if listen is None and mode == "peer" and self.zenoh_config is None:
            listen = DEFAULT_LISTEN
        _insert(conf, "mode", mode)
        if self.connect:
            _insert(conf, "connect/endpoints", list(self.connect))
        if listen:
            _insert(conf, "listen/endpoints", list(listen))
        if self.multicast is not None:
            _insert(conf, "scouting/multicast/enabled", self.multicast)
        if self.multicast and self.multicast_interface is not None:
            _insert(conf, "scouting/multicast/interface", self.multicast_interface)
        elif self.multicast is False:
            _insert(conf, "scouting/gossip/enabled", False)
        _insert(conf, "timestamping/enabled", True)
        return conf

    def effective_mode(self, conf: zenoh.Config) -> str:
        """The flag's mode, else the config file's, else peer."""
        if self.mode is not None:
            return self.mode
        from_file = json.loads(conf.get_json("mode"))
        return from_file if from_file in MODES else "peer"


def _insert(conf: zenoh.Config, key: str, value: object) -> None:
    try:
        conf.insert_json5(key, json.dumps(value))
    except Exception as exc:
        raise BusConfigError(f"invalid Zenoh setting {key}={value!r}: {exc}") from None


def open_session(config: BusConfig) -> zenoh.Session:
    # Zenoh's HLC replaces timestamps more than UHLC_MAX_DELTA_MS ahead of this host's clock by its own
    # (500 ms by default, read once per process): a source whose clock is 2 s ahead would lose its stamps.
    os.environ.setdefault("UHLC_MAX_DELTA_MS", HLC_MAX_DELTA_MS)
    try:
        return zenoh.open(config.to_zenoh())
    except BusConfigError:
        raise
    except Exception as exc:
        raise BusConfigError(f"cannot open a Zenoh session ({config.mode or 'mode from the config file'}): "
                             f"{plain(str(exc))}") from None


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags every command that touches the bus takes."""
    group = parser.add_argument_group("Zenoh bus")
    group.add_argument("--mode", choices=MODES, default=None,
                       help="Zenoh mode (default: the --zenoh-config file's, else peer)")
    group.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                       help="endpoint to connect to, e.g. tcp/192.168.1.10:7447 (repeatable)")
    group.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                       help="endpoint to listen on (repeatable; default for a peer: tcp/127.0.0.1:0)")
    group.add_argument("--no-multicast", action="store_true",
                       help="turn multicast scouting off (then use --connect/--listen)")
    group.add_argument("--multicast-interface", default=None,
                       help="interface for multicast scouting (default: lo, this machine only; 'auto' for the LAN)")
    group.add_argument("--zenoh-config", type=Path, default=None, metavar="FILE",
                       help="a Zenoh JSON5 config file; the flags above, where given, override it")


def bus_config_from_args(args: argparse.Namespace) -> BusConfig:
    """Flags not given stay None with a config file (the file decides) and take softtwin's defaults without."""
    with_file = args.zenoh_config is not None
    return BusConfig(
        mode=args.mode if args.mode is not None or with_file else "peer",
        connect=tuple(args.connect),
        listen=tuple(args.listen) if args.listen is not None else None,
        multicast=False if args.no_multicast else (None if with_file else True),
        multicast_interface=args.multicast_interface or (None if with_file else "lo"),
        zenoh_config=args.zenoh_config,
    )
