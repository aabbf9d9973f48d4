"""`softtwin view FILE.mcap... [--robot R] [--save out.rrd]`: a recording in Rerun.

With ``--save`` the recording is converted headless into an .rrd carrying the default
blueprint; without it a native Rerun viewer is spawned and the data streamed to it.
(``--live`` from Zenoh and ``--serve`` of the web viewer are not implemented yet.)
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from softtwin.ids import validate_robot_id


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("files", nargs="+", type=Path, metavar="FILE.mcap",
                   help="recording files, session manifests or folders (a split session is one timeline)")
    p.add_argument("--robot", help="only this robot's streams (default: every robot in the recording)")
    p.add_argument("--save", type=Path, metavar="OUT.rrd", help="write an .rrd (headless) instead of spawning a viewer")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--live", action="store_true", help="(not implemented yet) live from Zenoh")
    p.add_argument("--serve", action="store_true", help="(not implemented yet) serve the web viewer on loopback")


def _fail(msg: str) -> int:
    print(f"softtwin view: {msg}", file=sys.stderr)
    return 2


def run(args: argparse.Namespace) -> int:
    import rerun as rr

    from softtwin.replay.timeline import Timeline
    from softtwin.tools.mcap_files import RecordingError
    from softtwin.view.blueprint import APP_ID, build_blueprint
    from softtwin.view.convert import camera_projector, convert, softtwin_topics

    if args.live or args.serve:
        return _fail("--live and --serve are not implemented yet; use --save OUT.rrd (then `rerun OUT.rrd`)")
    include: tuple[str, ...] = ("softtwin/**",)
    if args.robot is not None:
        try:
            validate_robot_id(args.robot)
        except Exception as exc:
            return _fail(f"invalid --robot {args.robot!r}: {exc}")
        include = (f"softtwin/{args.robot}/**",)
    from softtwin.tools.mcap_files import MAGIC, MANIFEST_SUFFIX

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
        if args.save is not None and args.save.parent and not args.save.parent.exists():
            return _fail(f"{args.save.parent}: no such directory")
        rec = rr.RecordingStream(APP_ID)
        blueprint = build_blueprint()
        try:
            if args.save is not None:
                rec.save(str(args.save), default_blueprint=blueprint)
            else:
                rec.spawn(default_blueprint=blueprint)
        except Exception as exc:
            where = f"cannot write {args.save}" if args.save is not None else "cannot spawn the Rerun viewer"
            return _fail(f"{where}: {exc}")
        t0 = time.perf_counter()
        try:
            stats = convert(timeline, rec, progress=not args.no_progress, project=camera_projector(timeline))
        except Exception as exc:
            return _fail(f"conversion failed: {type(exc).__name__}: {exc}")
        finally:
            rec.flush()
            rec.disconnect()
        wall = time.perf_counter() - t0
    finally:
        timeline.close()
    entities = len(set(stats.logged) | set(stats.static))
    dest = str(args.save) if args.save is not None else "the viewer"
    print(f"view: {stats.messages} messages, {sum(stats.logged.values())} samples on {entities} entities "
          f"-> {dest} in {wall:.2f} s (recording {timeline.duration_s:.2f} s)")
    for reason, n in sorted(stats.skipped.items()):
        print(f"  skipped {n}: {reason}")
    return 0
