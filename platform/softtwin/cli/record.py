"""`softtwin record`: record key expressions to MCAP until SIGINT/SIGTERM or a remote stop."""

from __future__ import annotations

import argparse
import json
import mimetypes
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

from softtwin import keys
from softtwin.bus.session import BusConfigError, open_session
from softtwin.cli.bus_args import add_bus_arguments, bus_config_from_args
from softtwin.cli.common import fail, host_metadata, software_versions, stop_event_on_signals
from softtwin.errors import ConfigError
from softtwin.msgs import SchemaRegistry
from softtwin.record.files import OutputError
from softtwin.record.leftovers import recover_leftovers
from softtwin.record.recorder import Recorder, RecorderConfig
from softtwin.record.service import RecorderService
from softtwin.record.writer import DEFAULT_CHUNK_SIZE_BYTES, WriterConfig


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("keyexprs", nargs="*", default=[keys.ALL_DATA], metavar="KEYEXPR",
                   help=f"key expressions to record (default: {keys.ALL_DATA})")
    p.add_argument("--exclude", action="append", default=[], metavar="KEYEXPR",
                   help="key expression to skip (repeatable)")
    p.add_argument("-o", "--output", type=Path, default=None,
                   help="output file (default: recordings/rec-<UTC time>.mcap)")
    p.add_argument("--split-size", type=float, default=None, metavar="MB", help="start a new file after MB megabytes")
    p.add_argument("--split-duration", type=float, default=None, metavar="S", help="start a new file every S seconds")
    p.add_argument("--compression", choices=("zstd", "lz4", "none"), default="zstd")
    p.add_argument("--chunk-size", type=int, default=DEFAULT_CHUNK_SIZE_BYTES // 1024, metavar="KB",
                   help=f"MCAP chunk size (default {DEFAULT_CHUNK_SIZE_BYTES // 1024} KB; the recorder keeps one "
                        "index per chunk in memory until the file closes, and a reader opens every one)")
    p.add_argument("--flush-interval", type=float, default=1.0, metavar="S",
                   help="close, flush and fsync the open chunk every S seconds: the crash loss bound (default 1)")
    p.add_argument("--no-fsync", action="store_true", help="flush without fsync (faster, loses more on power loss)")
    p.add_argument("--queue-size", type=int, default=500_000, metavar="N", help="queue bound in messages")
    p.add_argument("--queue-mb", type=float, default=1024, metavar="MB", help="queue bound in megabytes")
    p.add_argument("--attach", action="append", type=Path, default=[], metavar="FILE",
                   help="attach a file (model, rig, calibration) to every split (repeatable)")
    p.add_argument("--latched", action="append", default=[], metavar="KEYEXPR",
                   help="also repeat the latest sample of these keys at the head of each split")
    p.add_argument("--record-replayed", action="store_true", help="record samples that a replayer publishes")
    p.add_argument("--idle", action="store_true", help="wait for a remote start instead of recording at once")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    p.add_argument("--quiet", action="store_true", help="no live status line")
    add_bus_arguments(p)


def build_config(args: argparse.Namespace) -> RecorderConfig:
    output = args.output or Path("recordings") / f"rec-{datetime.now(timezone.utc):%Y%m%d-%H%M%S}.mcap"
    writer = WriterConfig(
        output=output,
        split_size_bytes=int(args.split_size * 1e6) if args.split_size else None,
        split_duration_s=args.split_duration,
        compression=args.compression,
        chunk_size_bytes=args.chunk_size * 1024,
        flush_interval_s=args.flush_interval,
        fsync=not args.no_fsync,
        resume=True,
    )
    return RecorderConfig(writer=writer, keyexprs=tuple(args.keyexprs), exclude=tuple(args.exclude),
                          queue_max_messages=args.queue_size, queue_max_bytes=int(args.queue_mb * 1e6),
                          record_replayed=args.record_replayed, latched_keyexprs=tuple(args.latched))


def _attachments(paths: list[Path]) -> list[tuple[str, str, bytes]]:
    out = []
    for path in paths:
        media_type = mimetypes.guess_type(path.name)[0] or "application/octet-stream"
        out.append((path.name, media_type, path.read_bytes()))
    return out


def _status_printer(quiet: bool):
    tty = sys.stderr.isatty()
    last = [0.0]

    def show(st: dict) -> None:
        if quiet or not st.get("recording"):
            return
        now = time.monotonic()
        if not tty and now - last[0] < 5:
            return
        last[0] = now
        line = (f"rec {Path(st['file'] or '-').name}  {st['written']} msgs  "
                f"{st.get('receive_rate_hz', 0):8.0f} msg/s  queue {st['queue_depth']}  "
                f"drops {st['dropped']}  {st['bytes_written'] / 1e6:.1f} MB"
                + (f"  ERROR {st['error']}" if st.get("error") else ""))
        print(("\r" + line + "   ") if tty else line, end="" if tty else "\n", file=sys.stderr, flush=True)
    return show


def run(args: argparse.Namespace) -> int:
    try:
        config = build_config(args)
        attachments = _attachments(args.attach)
    except (ConfigError, OSError) as exc:
        return fail(str(exc))
    for line in recover_leftovers(config.writer.output.parent):
        print(line, file=sys.stderr)
    try:
        session = open_session(bus_config_from_args(args))
    except BusConfigError as exc:
        return fail(str(exc))
    stop = stop_event_on_signals()
    registry = SchemaRegistry.default()
    meta = {**software_versions(), **host_metadata(), "zenoh_id": str(session.info.zid()),
            "command": " ".join(sys.argv)}

    def make(cfg: RecorderConfig) -> Recorder:
        return Recorder(session, cfg, registry, session_metadata=meta, attachments=attachments)

    try:
        service = RecorderService(session, config, make, start=not args.idle,
                                  on_status=_status_printer(args.quiet))
    except (OutputError, ConfigError, OSError) as exc:
        session.close()
        return fail(str(exc))
    resumed = service.recorder.resumed if service.recorder is not None else None
    if resumed is not None:
        print(f"continuing unfinished session {resumed.session_id} (its recorder stopped without finishing): "
              f"split {resumed.next_index} -> {service.recorder.status()['file']}", file=sys.stderr)
    if not args.quiet:
        target = config.writer.output if not args.idle else "(idle: waiting for softtwin/@ctl/recorder/start)"
        print(f"recording {' '.join(config.keyexprs)} -> {target}; Ctrl-C to stop", file=sys.stderr)
    deadline = None if args.duration is None else time.monotonic() + args.duration
    error_since = None
    while not stop.wait(0.1):
        now = time.monotonic()
        if deadline is not None and now >= deadline:
            break
        if service.recorder is not None and service.recorder.error:
            # a write error (disk full) ended the recording; one status period so monitors see why
            if error_since is None:
                error_since = now
                print(f"recording stopped: {service.recorder.error}", file=sys.stderr, flush=True)
            if now - error_since >= 1.2:
                break
    result = service.close()
    final_status = service.recorder.stats() if service.recorder else {}
    session.close()
    if sys.stderr.isatty() and not args.quiet:
        print(file=sys.stderr)
    summary = {"files": result.get("files", []), "error": result.get("error"),
               "received": int(final_status.get("received_total", 0)),
               "written": int(final_status.get("written_total", 0)),
               "dropped": int(final_status.get("dropped_total", 0))}
    print(json.dumps(summary))
    return 1 if summary["error"] else 0
