"""`softtwin view [FILE.mcap...] [--live] [--robot R] [--save out.rrd] [--serve]`: softtwin in Rerun.

`--live --foxglove [--port 8765]` serves the live bus to the Foxglove app instead
(`softtwin.view.foxglove_live`).

From recordings (a split session is one timeline) or live from Zenoh (`softtwin.view.live`),
through the same `Converter`, with the default blueprint. `--save` writes an .rrd headless;
`--serve` serves the web viewer on 127.0.0.1 (`softtwin.view.serve`); both can be combined;
with neither a native Rerun viewer is spawned.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from pathlib import Path

from softtwin import keys
from softtwin.bus.session import BusConfigError, open_session
from softtwin.cli.bus_args import add_bus_arguments, bus_config_from_args
from softtwin.cli.common import stop_event_on_signals
from softtwin.errors import SofttwinError
from softtwin.ids import validate_robot_id
from softtwin.keys import parse_data_key
from softtwin.mcapio.records import MAGIC, RecordingError
from softtwin.mcapio.sessions import MANIFEST_SUFFIX
from softtwin.msgs import SchemaRegistry
from softtwin.replay.timeline import Timeline


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("files", nargs="*", type=Path, metavar="FILE.mcap",
                   help="recording files, session manifests or folders (a split session is one timeline)")
    p.add_argument("--live", action="store_true", help="live from Zenoh instead of files (Ctrl-C to stop)")
    p.add_argument("--robot", help="only this robot's streams (default: every robot)")
    p.add_argument("--save", type=Path, metavar="OUT.rrd", help="write an .rrd (headless) instead of spawning a viewer")
    p.add_argument("--serve", action="store_true", help="serve the web viewer on 127.0.0.1 and print its URL")
    p.add_argument("--web-port", type=int, default=9090, help="web viewer port of --serve (default 9090, 0: any)")
    p.add_argument("--grpc-port", type=int, default=9876, help="gRPC port of --serve (default 9876, 0: any)")
    p.add_argument("--max-mesh-hz", type=float, default=30.0, metavar="HZ",
                   help="live: log mesh frames at most this often (default 30)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="live or --serve: stop after S seconds")
    p.add_argument("--no-data-warning", type=float, default=3.0, metavar="S",
                   help="live: say so when nothing arrived after S seconds (default 3; keeps waiting)")
    p.add_argument("--nice", type=int, default=19, metavar="N",
                   help="live: niceness of decoding and logging (receiving stays at normal priority), best effort "
                   "beside the pipeline (default 19, which also means SCHED_IDLE: only CPU time nobody else "
                   "wants; 0: same priority)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--foxglove", action="store_true",
                   help="live: serve the bus over the Foxglove WebSocket protocol (channels, schemas and encodings "
                   "as recorded) instead of Rerun; open it in the Foxglove app")
    p.add_argument("--port", type=int, default=8765, help="--foxglove: WebSocket port (default 8765, 0: any)")
    p.add_argument("--bind", default="127.0.0.1", metavar="ADDRESS",
                   help="--foxglove: address to listen on (default 127.0.0.1, loopback only)")
    add_bus_arguments(p)


def _fail(msg: str) -> int:
    print(f"softtwin view: {msg}", file=sys.stderr)
    return 2


def _say(msg: str) -> None:
    print(f"softtwin view: {msg}", file=sys.stderr, flush=True)


def run(args: argparse.Namespace) -> int:
    # lazy: loads only when the command runs (keeps the CLI's start light)
    from softtwin.view.serve import ServeConfig, ViewerSinkError, WebViewerServer

    if args.robot is not None:
        try:
            validate_robot_id(args.robot)
        except Exception as exc:
            return _fail(f"invalid --robot {args.robot!r}: {exc}")
    if args.live and args.files:
        return _fail("give recording files or --live, not both")
    if not args.live and not args.files:
        return _fail("give recording files (FILE.mcap ...) or --live")
    if args.duration is not None and not args.duration > 0:
        return _fail("--duration must be positive")
    if args.foxglove:
        if not args.live:
            return _fail("--foxglove serves the live bus: add --live (Foxglove opens recordings by itself)")
        if args.save is not None or args.serve:
            return _fail("--foxglove serves Foxglove, not Rerun: drop --save and --serve")
        return _run_foxglove(args)
    if args.save is not None and args.save.parent and not args.save.parent.exists():
        return _fail(f"{args.save.parent}: no such directory")
    server = None
    try:
        if args.serve:
            try:
                nice = min(max(args.nice, 0), 19) if args.live else 0
                server = WebViewerServer(ServeConfig(grpc_port=args.grpc_port, web_port=args.web_port,
                                                     nice=nice)).start()
            except (SofttwinError, ViewerSinkError) as exc:
                return _fail(str(exc))
            print(f"softtwin view: web viewer at {server.web_url}  (gRPC {server.grpc_url}; loopback only)",
                  file=sys.stderr, flush=True)
        return _run_live(args, server) if args.live else _run_files(args, server)
    finally:
        if server is not None:
            server.stop()


def _wait(stop, duration_s: float | None, server, tick=None) -> None:
    """Until a signal, the duration, or the served viewer's death; `tick(elapsed_s)` about 10 times a second."""
    t0 = time.monotonic()
    while not stop.wait(0.1):
        elapsed = time.monotonic() - t0
        if tick is not None:
            tick(elapsed)
        if duration_s is not None and elapsed >= duration_s:
            return
        if server is not None and not server.alive():
            _say("the rerun web viewer server exited")
            return


def _run_live(args: argparse.Namespace, server) -> int:
    # lazy: pulls in PIL, pyarrow, rerun
    from softtwin.view.convert import ConvertConfig, Converter
    from softtwin.view.live import LiveConfig, LiveViewer, yield_cpu
    from softtwin.view.serve import ViewerSinkError, open_stream

    try:
        config = LiveConfig(robot=args.robot, max_mesh_hz=args.max_mesh_hz)
        bus = bus_config_from_args(args)
    except SofttwinError as exc:
        return _fail(str(exc))
    if not 0 <= args.nice <= 19:
        return _fail(f"--nice must be in 0..19, got {args.nice}")
    try:
        rec = open_stream(save=args.save, grpc_url=server.grpc_url if server is not None else None,
                          profile=args.robot)
    except ViewerSinkError as exc:
        return _fail(str(exc))
    # Rerun's threads (and those imports started) yield the CPU; this thread stays at normal priority, so
    # the Zenoh threads it starts next keep up with the publishers (BLOCK congestion control: a subscriber
    # that reads slowly would hold the pipeline's publishers up)
    yield_cpu(args.nice, exclude=(threading.get_native_id(),))
    if args.nice:
        # the logging thread holds the GIL most of the time: hand it over sooner (default 5 ms), so the Zenoh
        # callbacks waiting for it keep draining the sockets the publishers write to
        sys.setswitchinterval(0.0005)
    try:
        session = open_session(bus)
    except BusConfigError as exc:
        rec.disconnect()
        return _fail(str(exc))
    stop = stop_event_on_signals()
    # the live viewer rate-limits mesh frames as they arrive (`LiveConfig.max_mesh_hz`), before copying them
    viewer = LiveViewer(session, Converter(rec, config=ConvertConfig(mesh_hz=None)), config, logging_nice=args.nice)
    dest = ", ".join(x for x in (str(args.save) if args.save else "", "the web viewer" if server else "") if x) \
        or "the viewer"
    _say(f"live: {config.keyexpr} -> {dest}; Ctrl-C to stop")
    quiet = {"count": 0, "since": 0.0, "warned": False}  # data seen so far, since when unchanged, said so

    def tick(elapsed: float) -> None:
        n = viewer.total_received
        if n != quiet["count"]:
            if quiet["warned"]:
                _say("data arriving again")
            quiet.update(count=n, since=elapsed, warned=False)
        elif not quiet["warned"] and elapsed - quiet["since"] >= args.no_data_warning:
            quiet["warned"] = True
            if n == 0:
                _say(f"no data on {config.keyexpr} after {args.no_data_warning:g} s (is a pipeline running, with the "
                     f"same bus flags{'' if args.robot is None else ' and robot id'}?); still waiting")
            else:
                _say(f"no data on {config.keyexpr} for {args.no_data_warning:g} s (did the publisher go away?); "
                     f"still waiting")

    t0 = time.monotonic()
    try:
        _wait(stop, args.duration, server, tick)
    finally:
        viewer.close()
        session.close()
        rec.flush()
        rec.disconnect()
    summary = viewer.summary()
    summary["seconds"] = round(time.monotonic() - t0, 2)
    _say(f"live: {summary['received']} received, {summary['logged_messages']} logged on {summary['entities']} "
         f"entities; mesh {summary['mesh_logged']} frames at {summary['mesh_hz']:.1f} Hz "
         f"({summary['mesh_decimated']} decimated); dropped {summary['dropped_replaced']} replaced + "
         f"{summary['dropped_queue_full']} queue full; {summary['undecodable']} undecodable")
    print(json.dumps(summary), flush=True)
    return 0


def _run_foxglove(args: argparse.Namespace) -> int:
    # lazy: pulls in foxglove
    from softtwin.view.foxglove_live import FoxgloveBridge, FoxgloveConfig

    try:
        config = FoxgloveConfig(robot=args.robot, host=args.bind, port=args.port)
        bus = bus_config_from_args(args)
    except SofttwinError as exc:
        return _fail(str(exc))
    try:
        session = open_session(bus)
    except BusConfigError as exc:
        return _fail(str(exc))
    stop = stop_event_on_signals()
    try:
        bridge = FoxgloveBridge(session, config, SchemaRegistry.default())
    except Exception as exc:  # the port is taken, the address is not this host's
        session.close()
        return _fail(f"cannot serve on {args.bind}:{args.port}: {exc}")
    _say(f"foxglove: {config.keyexpr} at {bridge.url} (open it in the Foxglove app: {bridge.app_url()}); "
         f"Ctrl-C to stop")
    t0 = time.monotonic()
    try:
        _wait(stop, args.duration, None)
    finally:
        bridge.close()
        session.close()
    summary = {**bridge.summary(), "seconds": round(time.monotonic() - t0, 2)}
    _say(f"foxglove: {summary.get('received', 0)} received, {summary.get('forwarded', 0)} forwarded on "
         f"{summary['channels']} channels, {summary['subscriptions']} subscriptions")
    print(json.dumps(summary), flush=True)
    return 0


def _robots(topics) -> tuple[str, ...]:
    return tuple(sorted({p[0] for p in map(parse_data_key, topics) if p is not None}))


def _run_files(args: argparse.Namespace, server) -> int:
    # lazy: pulls in PIL, pyarrow, rerun
    from softtwin.view.convert import camera_projector, convert, softtwin_topics
    from softtwin.view.serve import ViewerSinkError, open_stream

    include = (keys.ALL_DATA if args.robot is None else keys.robot_keys(args.robot),)
    for f in args.files:
        if not f.exists():
            return _fail(f"{f}: no such file")
        if f.is_file() and not f.name.endswith(MANIFEST_SUFFIX):
            with open(f, "rb") as fh:
                if fh.read(len(MAGIC)) != MAGIC:
                    return _fail(f"{f}: not an MCAP file")
    try:
        timeline = Timeline(list(args.files), include=include)
    except RecordingError as exc:
        return _fail(str(exc))
    except Exception as exc:  # garbage that the MCAP reader chokes on in its own way
        return _fail(f"{', '.join(map(str, args.files))}: not a readable MCAP recording ({type(exc).__name__})")
    try:
        if not softtwin_topics(timeline.topics()):
            what = f"robot {args.robot!r}" if args.robot else "softtwin"
            return _fail(f"{', '.join(map(str, args.files))}: no {what} streams in this recording")
        try:
            rec = open_stream(save=args.save, grpc_url=server.grpc_url if server is not None else None,
                              recording_id=timeline.session_metadata().get("session_id") or None,
                              profile=timeline.session_metadata().get("profile") or args.robot,
                              robots=_robots(timeline.topics()))
        except ViewerSinkError as exc:
            return _fail(str(exc))
        project = camera_projector(timeline)  # before the clock: it imports OpenCV (the session's camera model)
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            stats = convert(timeline, rec, progress=not args.no_progress, project=project)
        except Exception as exc:
            rec.disconnect()
            return _fail(f"conversion failed: {type(exc).__name__}: {exc}")
        rec.flush()
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    finally:
        timeline.close()
    entities = len(set(stats.logged) | set(stats.static))
    dest = ", ".join(x for x in (str(args.save) if args.save else "", "the web viewer" if server else "") if x) \
        or "the viewer"
    print(f"view: {stats.messages} messages, {sum(stats.logged.values())} samples on {entities} entities "
          f"-> {dest} in {wall:.2f} s, {cpu:.2f} s CPU (recording {timeline.duration_s:.2f} s)", flush=True)
    for reason, n in sorted(stats.skipped.items()):
        print(f"  skipped {n}: {reason}", flush=True)
    if server is not None:
        _say("serving the recording; Ctrl-C to stop")
        _wait(stop_event_on_signals(), args.duration, server)
    rec.disconnect()
    return 0
