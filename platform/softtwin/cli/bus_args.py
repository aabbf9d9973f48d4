"""The command-line flags of the bus and of the CPU latency request, turned into their typed configs here."""

from __future__ import annotations

import argparse
from pathlib import Path

from softtwin.bus.cpu_latency import DEVICE, CpuLatencyRequest
from softtwin.bus.session import MODES, BusConfig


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


def add_cpu_latency_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--cpu-dma-latency", type=int, default=None, metavar="US",
                        help="while running, hold a PM QoS request that keeps this machine's idle CPUs out of "
                             "sleep states slower than US microseconds to leave (0: poll); lowers per-message "
                             "latency, costs power; needs write access to /dev/cpu_dma_latency")


def cpu_latency_request_from_args(args: argparse.Namespace, device: Path = DEVICE) -> CpuLatencyRequest | None:
    """The request the flag asks for (None without the flag); CpuLatencyError when it cannot be held."""
    limit = getattr(args, "cpu_dma_latency", None)
    return None if limit is None else CpuLatencyRequest(limit, device)
