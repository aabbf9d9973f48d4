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

import json
import os
from dataclasses import dataclass
from pathlib import Path

import zenoh

from softtwin.bus.config_file import ZenohConfigFileError, load_zenoh_config, plain
from softtwin.errors import SofttwinError

MODES = ("peer", "client", "router")
DEFAULT_LISTEN = ("tcp/127.0.0.1:0",)
HLC_MAX_DELTA_MS = "10000"  # accept source clocks up to 10 s ahead (measured: tests/e2e/test_faults_clock_offset.py)
_ENDPOINT_PROTOCOLS = ("tcp/", "udp/", "tls/", "quic/", "unixsock-stream/", "ws/")


class BusConfigError(SofttwinError, ValueError):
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
