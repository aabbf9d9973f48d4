"""`softtwin replay`: put a recording (or a split session) back on the bus."""

from __future__ import annotations

import argparse
import json
import sys
import threading
from pathlib import Path

from softtwin import keys
from softtwin.bus.robot_claim import RobotClaim, RobotIdInUseError
from softtwin.bus.session import BusConfigError, open_session
from softtwin.cli.bus_args import add_bus_arguments, bus_config_from_args
from softtwin.cli.common import fail, stop_event_on_signals
from softtwin.errors import ConfigError
from softtwin.ids import InvalidRobotIdError
from softtwin.mcapio.records import RecordingError
from softtwin.replay.player import Player, ReplayConfig
from softtwin.replay.service import ReplayService
from softtwin.replay.timeline import Timeline


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("files", nargs="+", type=Path, metavar="FILE",
                   help="MCAP files, a NAME.session.json manifest or a session folder; one timeline")
    speed = p.add_mutually_exclusive_group()
    speed.add_argument("--rate", type=float, default=1.0, help="playback speed factor, 0.01 to 100 (default 1)")
    speed.add_argument("--as-fast-as-possible", action="store_true",
                       help="no timing: publish as fast as the bus takes it")
    p.add_argument("--start", type=float, default=0.0, metavar="S", help="start S seconds into the recording")
    p.add_argument("--end", type=float, default=None, metavar="S", help="stop S seconds into the recording")
    p.add_argument("--loop", action="store_true", help="play again from --start when the end is reached")
    p.add_argument("--include", action="append", default=[], metavar="KEYEXPR", help="replay only these keys")
    p.add_argument("--exclude", action="append", default=[], metavar="KEYEXPR", help="do not replay these keys")
    p.add_argument("--prefix", default=None, metavar="P", help="publish KEY as P/KEY")
    p.add_argument("--paused", action="store_true", help="start paused (resume with softtwin/@ctl/replay/resume)")
    p.add_argument("--wait-subscribers", type=float, default=1.0, metavar="S",
                   help="give subscribers S seconds to match before the first sample (default 1)")
    add_bus_arguments(p)


def run(args: argparse.Namespace) -> int:
    try:
        config = ReplayConfig(rate=args.rate, as_fast_as_possible=args.as_fast_as_possible, start_s=args.start,
                              end_s=args.end, loop=args.loop, prefix=args.prefix)
        timeline = Timeline(args.files, include=tuple(args.include), exclude=tuple(args.exclude))
    except (ConfigError, RecordingError, OSError) as exc:
        return fail(str(exc))
    try:
        session = open_session(bus_config_from_args(args))
    except BusConfigError as exc:
        return fail(str(exc))
    try:
        claims = _claim_robots(session, timeline, args.prefix)
    except (RobotIdInUseError, InvalidRobotIdError) as exc:
        session.close()
        timeline.close()
        return fail(f"cannot replay: {exc}")
    stop = stop_event_on_signals()
    player = Player(session, timeline, config)
    if args.paused:
        player.pause()  # before the control queryables exist: a status query must never see "playing" first
    service = ReplayService(session, player)
    print(f"replaying {timeline.message_count} messages, {timeline.duration_s:.1f} s, "
          f"{len(timeline.files)} file(s), keys: {len(timeline.topics())}", file=sys.stderr)
    if args.wait_subscribers > 0:
        stop.wait(args.wait_subscribers)
    thread = threading.Thread(target=player.run, name="player", daemon=True)
    thread.start()
    while not player.finished.wait(0.1):
        if stop.is_set():
            player.stop()
    thread.join(timeout=5)
    service.close()
    player.close()
    for claim in claims:
        claim.close()
    session.close()
    timeline.close()
    summary = player.status()
    print(f"published {summary['published']} samples; lateness p50 {_us(summary['lateness_p50_us'])}, "
          f"p99 {_us(summary['lateness_p99_us'])}, max {_us(summary['lateness_max_us'])}", file=sys.stderr)
    print(json.dumps(summary))
    return 0


def _claim_robots(session, timeline: Timeline, prefix: str | None) -> list[RobotClaim]:
    """A replay puts its robots' data on their own keys: like a live source it claims their ids, so a replay
    and a live run of one robot never mix in a recorder (under --prefix the keys are others: no claim)."""
    if prefix:
        return []
    robots = sorted({parsed[0] for parsed in map(keys.parse_data_key, timeline.topics()) if parsed is not None})
    claims: list[RobotClaim] = []
    try:
        for robot in robots:
            claims.append(RobotClaim(session, robot, "replay"))
    except BaseException:
        for claim in claims:
            claim.close()
        raise
    return claims


def _us(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.0f} us"
