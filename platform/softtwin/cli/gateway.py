"""`softtwin gateway`: armature streams from Zenoh to MQTT for headsets (see viewers/PROTOCOL.md)."""

from __future__ import annotations

import argparse
import json
import os
import socket
import sys
import time
from pathlib import Path

from softtwin.bus.cpu_latency import CpuLatencyError
from softtwin.bus.session import BusConfigError, open_session
from softtwin.cli.bus_args import (
    add_bus_arguments,
    add_cpu_latency_argument,
    bus_config_from_args,
    cpu_latency_request_from_args,
)
from softtwin.cli.common import fail, stop_event_on_signals
from softtwin.errors import ConfigError, SofttwinError
from softtwin.gateway.mqtt_link import (
    MQTT_VERSIONS,
    MqttConfig,
    MqttConfigError,
    MqttLink,
    parse_broker_url,
    read_password_file,
)
from softtwin.gateway.node import FORMATS, GatewayConfig, GatewayNode
from softtwin.gateway.rig_assets import rig_assets
from softtwin.ids import InvalidRobotIdError
from softtwin.msgs import SchemaRegistry
from softtwin.profiles import ProfileError, load_profile

SWITCH_INTERVAL_S = 0.0005


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--broker", required=True, metavar="URL", help="mqtt://HOST:PORT (or mqtts://HOST:PORT for TLS)")
    p.add_argument("--username", default=None, help="MQTT user name")
    p.add_argument("--password-file", type=Path, default=None, metavar="FILE",
                   help="file whose first line is the MQTT password (never on the command line)")
    p.add_argument("--tls", action="store_true", help="TLS to the broker (verifies its certificate)")
    p.add_argument("--cafile", type=Path, default=None, help="CA certificate(s) to verify the broker with")
    p.add_argument("--robot", action="append", default=[], metavar="R",
                   help="robot to forward (repeatable; default: every robot on the bus)")
    p.add_argument("--max-rate", type=float, default=60.0, metavar="HZ",
                   help="latest-wins rate limit per robot (default 60, the headset's frame rate; 0: none)")
    p.add_argument("--format", choices=FORMATS, default="json",
                   help="json: softtwin/<robot>/armature; binary: softtwin/<robot>/armature/bin")
    p.add_argument("--mqtt-version", choices=tuple(MQTT_VERSIONS), default="3.1.1")
    p.add_argument("--profile", default="bellows-finger", help="profile of the robots' rig (name or TOML file)")
    p.add_argument("--rig-vertices", type=int, default=None, help="vertices of the served rig (default: the profile's)")
    p.add_argument("--websocket", type=int, default=None, metavar="PORT",
                   help="also serve the poses on ws://HOST:PORT/ws and the WebXR page over HTTP (0: a free port)")
    p.add_argument("--websocket-host", default="127.0.0.1",
                   help="address the WebSocket endpoint binds to (default 127.0.0.1, this machine only)")
    p.add_argument("--webxr-dir", type=Path, default=None, metavar="DIR",
                   help="folder of the WebXR page served at / (default: the page installed with softtwin)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    add_cpu_latency_argument(p)
    add_bus_arguments(p)


def _mqtt_config(args: argparse.Namespace) -> MqttConfig:
    host, port, tls = parse_broker_url(args.broker)
    password = read_password_file(args.password_file) if args.password_file is not None else None
    if password is not None and args.username is None:
        raise MqttConfigError("--password-file needs --username")
    return MqttConfig(host=host, port=port, username=args.username, password=password, tls=tls or args.tls,
                      cafile=args.cafile, mqtt_version=args.mqtt_version)


def _start_fanout(args: argparse.Namespace):
    """The WebSocket endpoint if asked for (None otherwise), started; ConfigError for a bad --webxr-dir,
    FanoutError if it cannot listen."""
    if args.websocket is None:
        return None
    # lazy: pulls in websockets
    from softtwin.gateway.websocket import WebSocketFanout

    if args.webxr_dir is not None and not (args.webxr_dir / "index.html").is_file():
        raise ConfigError(f"--webxr-dir {args.webxr_dir} has no index.html")
    fanout = WebSocketFanout(args.websocket_host, args.websocket, args.webxr_dir, {})
    fanout.start()
    return fanout


def run(args: argparse.Namespace) -> int:
    """The gateway, with the PM QoS request of --cpu-dma-latency held while it runs (if asked for)."""
    try:
        cpu_latency = cpu_latency_request_from_args(args)
    except CpuLatencyError as exc:
        return fail(str(exc))
    if cpu_latency is not None:
        print(f"holding /dev/cpu_dma_latency at {cpu_latency.limit_us} us while running", file=sys.stderr)
    try:
        return _serve(args)
    finally:
        if cpu_latency is not None:
            cpu_latency.close()


def _serve(args: argparse.Namespace) -> int:
    gateway_id = f"{socket.gethostname()}-{os.getpid()}"
    try:
        mqtt_config = _mqtt_config(args)
        config = GatewayConfig(robots=tuple(dict.fromkeys(args.robot)), max_rate_hz=args.max_rate, fmt=args.format,
                               gateway_id=gateway_id)
        profile = load_profile(args.profile)
        if args.rig_vertices is not None and args.rig_vertices < 100:
            raise ConfigError("--rig-vertices must be at least 100")
        rig = rig_assets(profile, args.rig_vertices)
        session = open_session(bus_config_from_args(args))
    except (MqttConfigError, InvalidRobotIdError, ProfileError, BusConfigError, ConfigError, OSError) as exc:
        return fail(str(exc))

    def link_factory(robot, will, on_connect):
        return MqttLink(mqtt_config, f"softtwin-gw-{gateway_id}-{robot}", will=will, on_connect_messages=on_connect)

    try:
        fanout = _start_fanout(args)
    except SofttwinError as exc:   # ConfigError, FanoutError (cannot listen)
        session.close()
        return fail(str(exc))
    # Poses step in Zenoh's receive threads (two), beside the diagnostics and MQTT network threads; a
    # thread that wants the GIL waits up to the switch interval (5 ms by default) while another one runs
    # Python code.
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    stop = stop_event_on_signals()
    node = GatewayNode(session, config, rig, SchemaRegistry.default(), link_factory, fanout=fanout)
    which = ", ".join(config.robots) if config.robots else "every robot"
    if fanout is not None:
        print(f"websocket ws://{fanout.host}:{fanout.port}/ws, WebXR page http://{fanout.host}:{fanout.port}/",
              file=sys.stderr, flush=True)
    print(f"gateway {gateway_id}: softtwin/*/armature ({which}) -> {args.broker} as {args.format}, "
          f"max {args.max_rate:g} Hz per robot; Ctrl-C to stop", file=sys.stderr, flush=True)
    deadline = None if args.duration is None else time.monotonic() + args.duration
    while not stop.wait(0.1):
        if deadline is not None and time.monotonic() >= deadline:
            break
    summary = node.close()
    session.close()
    if fanout is not None:
        summary["websocket"] = vars(fanout.stats())
        fanout.close()
    print(json.dumps(summary), flush=True)
    return 0
