"""`softtwin session`: arguments, progress on the terminal, the summary; errors without tracebacks."""

from __future__ import annotations

import argparse
import json
import sys
from datetime import datetime, timezone
from pathlib import Path

from softtwin.bus.session import BusConfigError, open_session
from softtwin.cli.bus_args import add_bus_arguments, bus_config_from_args
from softtwin.cli.common import fail, host_metadata, software_versions, stop_event_on_signals
from softtwin.errors import ConfigError, SofttwinError
from softtwin.ids import InvalidRobotIdError, validate_robot_id
from softtwin.msgs import SchemaRegistry
from softtwin.profiles import ProfileError, load_profile
from softtwin.station.references import KINDS, ReferenceConfig


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--profile", default="flex-finger", help="robot profile, built-in name or TOML path "
                        "(a station profile: sensors.kind = station; default flex-finger; bellows-finger runs a "
                        "calibration session of the colour-sensor actuator)")
    parser.add_argument("--robot", default=None, help="robot id (default: the profile's, flex1)")
    parser.add_argument("--inputs", choices=KINDS, default="pseudo-random",
                        help="reference sequence: pseudo-random levels and hold times (APRBS), or a staircase "
                             "up and down")
    parser.add_argument("--duration", type=float, default=60.0, metavar="S", help="seconds (default 60)")
    parser.add_argument("-o", "--output", type=Path, default=None, metavar="FILE.mcap",
                        help="recording (default recordings/session-<UTC time>.mcap)")
    parser.add_argument("--port", default=None, metavar="PATH",
                        help="the station's serial port or pyserial URL (default: an emulated station on a pty)")
    parser.add_argument("--camera", default="sim", metavar="sim|device:N|none",
                        help="frames at each sample: the virtual camera (emulated only), a camera device, or none")
    parser.add_argument("--camera-model", type=Path, default=None, metavar="FILE.json",
                        help="the real camera's plane model (softtwin camera model), needed for camera/radius "
                             "with --camera device:N")
    parser.add_argument("--no-radius", action="store_true", help="record frames without computing camera/radius")
    parser.add_argument("--rate", type=float, default=None, metavar="HZ",
                        help="sampling rate (default 10 Hz; 20 Hz on the virtual bellows rig)")
    parser.add_argument("--min-bar", type=float, default=0.0, help="lowest reference (bar, default 0)")
    parser.add_argument("--max-bar", type=float, default=None,
                        help="highest reference (bar, default the profile's max_pressure_bar)")
    parser.add_argument("--hold", type=float, nargs=2, default=(2.0, 8.0), metavar=("MIN", "MAX"),
                        help="pseudo-random hold times (s, default 2 8)")
    parser.add_argument("--step-hold", type=float, default=8.0, metavar="S", help="staircase hold per level (s)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the sequence, the plant and the camera noise")
    parser.add_argument("--timeout", type=float, default=None, metavar="S",
                        help="answer timeout per request (default: the profile's serial.timeout_s)")
    parser.add_argument("--max-failures", type=int, default=20, metavar="N",
                        help="end the session after N failed requests in a row (default 20: 2 s at 10 Hz)")
    parser.add_argument("--emulator-fault-rate", type=float, default=0.0, metavar="P",
                        help="emulated station: probability that an answer is spoiled (garbage, checksum, ...)")
    parser.add_argument("--emulator-hang-after", type=float, default=None, metavar="S",
                        help="emulated station: stop answering after S seconds (to see the session end cleanly)")
    parser.add_argument("--realtime", type=int, default=None, metavar="PRIO",
                        help="sample from a SCHED_FIFO thread at this priority (1-99; needs root or CAP_SYS_NICE): "
                             "keeps the 10 Hz stamps regular on a loaded machine")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    cal = parser.add_argument_group("bellows calibration session (--profile bellows-finger)")
    cal.add_argument("--configurations", type=int, default=1000, metavar="N",
                     help="configurations (P, A set points) to hold until settled and record (default 1000, "
                          "the paper's set)")
    cal.add_argument("--actuator-port", default=None, metavar="PATH",
                     help="the actuator board's serial port (with --port; default: the virtual rig)")
    cal.add_argument("--pressures", default="55-90", metavar="LO-HI",
                     help="pressure set points in board units (default 55-90, the board's range)")
    cal.add_argument("--angles", default="0-120", metavar="LO-HI[,LO-HI...]",
                     help="obstacle servo angle bands in degrees (default 0-120); an evaluation session can "
                          "use bands the calibration never saw")
    cal.add_argument("--settle-max", type=float, default=3.0, metavar="S",
                     help="longest wait for a configuration to settle (default 3 s)")
    cal.add_argument("--hold-after", dest="hold_after", type=float, default=0.4, metavar="S",
                     help="seconds recorded after a configuration settled (default 0.4)")
    cal.add_argument("--camera-every", type=int, default=2, metavar="N",
                     help="a camera frame every N-th sample (default 2)")
    add_bus_arguments(parser)


def _progress(info: dict) -> None:
    radius = info.get("radius_mm")
    rtxt = "straight/none" if radius is None else f"{radius:6.1f} mm"
    line = (f"  {info['elapsed_s']:6.1f} / {info['duration_s']:g} s"
            f"  ref {info.get('reference_bar', float('nan')):4.2f} bar"
            f"  p {info.get('pressure_bar', float('nan')):5.2f} bar  strain {info.get('strain_v', float('nan')):5.3f} V"
            f"  radius {rtxt}  samples {info['samples']}  errors {info['errors']}")
    if sys.stderr.isatty():
        print("\r" + line, end="", file=sys.stderr, flush=True)
    elif int(info["elapsed_s"]) % 10 == 0:
        print(line, file=sys.stderr, flush=True)


def format_summary(s: dict, files: list[str]) -> str:
    t, c = s["timing"], s["client"]
    lines = [f"softtwin session: {s['profile']} as {s['robot']} from {s['source']}, ended: {s['ended']}",
             f"  {s['samples']} samples of {s['requests']} requests over {s['duration_s']:.1f} s"
             + (f" ({s['skipped_ticks']} ticks skipped: the loop overran its period)"
                if s.get("skipped_ticks") else "")]
    if t.get("intervals"):
        lines.append(f"  host stamp jitter: p50 {t['jitter_p50_ms']:.3f} ms, p99 {t['jitter_p99_ms']:.3f} ms, "
                     f"max {t['jitter_max_ms']:.3f} ms")
    errs = ", ".join(f"{k}={v}" for k, v in c["errors"].items()) or "none"
    lines.append(f"  station errors: {errs}; lost answers {c['lost_answers']}, stale bytes {c['stale_bytes']}, "
                 f"reconnects {c['reconnects']}")
    if s.get("radius"):
        lines.append("  camera radius: " + ", ".join(f"{k}={v}" for k, v in sorted(s["radius"].items())))
    if "camera" in s:
        cam = s["camera"]
        lines.append(f"  camera: {cam['frames']} frames, {cam['dropped']} dropped (worker behind), "
                     f"{cam['failed']} failed")
    if "emulator" in s:
        e = s["emulator"]
        lines.append(f"  emulator: faults {e['faults'] or 'none'}, outlier glitches {e['outlier_glitches']}")
    lines.append(f"  scheduling: {s.get('realtime', 'off')}")
    lines.append(f"  recording: {', '.join(files) or 'none'}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    # lazy: pulls in scipy
    from softtwin.rigs import rig_for
    from softtwin.station.session import SessionConfig, StationSession

    try:
        profile = load_profile(args.profile)
    except ProfileError as exc:
        return fail(str(exc))
    if rig_for(profile).session == "calibration":
        return run_calibration(args, profile)
    if getattr(profile.sensors, "kind", None) != "station":
        return fail(f"profile {profile.name} is not a pressure-station profile (sensors.kind = station); "
                    "try --profile flex-finger")
    camera_model_json = None
    if args.camera_model is not None:
        # lazy: pulls in cv2
        from softtwin.camera.model import CameraModel, CameraModelError

        try:
            camera_model_json = CameraModel.load(args.camera_model).to_json()
        except CameraModelError as exc:
            return fail(f"cannot read the camera model {args.camera_model}: {exc}")
    output = args.output or Path("recordings") / f"session-{datetime.now(timezone.utc):%Y%m%dT%H%M%SZ}.mcap"
    try:
        refs = ReferenceConfig(kind=args.inputs, low_bar=args.min_bar,
                               high_bar=args.max_bar if args.max_bar is not None else profile.actuator.max_pressure_bar,
                               hold_s=tuple(args.hold), step_hold_s=args.step_hold, seed=args.seed)
        config = SessionConfig(duration_s=args.duration, rate_hz=args.rate or 10.0, output=output, port=args.port,
                               camera=args.camera, radius=not args.no_radius, references=refs,
                               camera_model_json=camera_model_json,
                               timeout_s=args.timeout if args.timeout is not None else profile.serial.timeout_s,
                               max_failures=args.max_failures, seed=args.seed,
                               emulator_fault_rate=args.emulator_fault_rate,
                               emulator_hang_after_s=args.emulator_hang_after, realtime_priority=args.realtime)
        bus = bus_config_from_args(args)
        robot = validate_robot_id(args.robot or profile.robot_id)
    except (ConfigError, InvalidRobotIdError, BusConfigError) as exc:
        return fail(str(exc))
    return _record_session(
        bus, output, args.json, _progress,
        lambda session, meta: StationSession(session, profile, robot, config, SchemaRegistry.default(), meta),
        lambda station: f"session: {profile.name} as {robot}, {config.duration_s:g} s of {args.inputs} references "
                        f"from {station.source}, camera {args.camera}, recording to {output}",
        format_summary,
        lambda summary: (f"the station stopped answering ({config.max_failures} requests in a row)"
                         if summary["ended"] == "station stopped answering" else None))


def _progress_calibration(info: dict) -> None:
    line = (f"  configuration {info['configuration']}/{info['configurations']}  P{info['pressure']} "
            f"A{info['angle_deg']}  samples {info['samples']}  frames {info['frames']}  errors {info['errors']}")
    if sys.stderr.isatty():
        print("\r" + line, end="", file=sys.stderr, flush=True)
    elif int(info["elapsed_s"]) % 10 == 0:
        print(line, file=sys.stderr, flush=True)


def format_calibration_summary(s: dict, files: list[str]) -> str:
    c, f, t = s["configurations"], s["footage"], s["timing"]
    board = s["sensor_board"]
    errs = ", ".join(f"{k}={v}" for k, v in board.get("by_reason", {}).items() if v) or "none"
    lines = [f"softtwin session: {s['profile']} as {s['robot']} from {s['source']}, ended: {s['ended']}",
             f"  {c['done']} of {c['planned']} {c['kind']} configurations; settled {c['settled']} "
             f"(median {c['settle_p50_s']:.2f} s, max {c['settle_max_s']:.2f} s), "
             f"{c['not_settled_within_max']} not within the limit",
             f"  {s['samples']} samples of {s['requests']} requests over {s['duration_s']:.1f} s"
             + (f" ({s['skipped_ticks']} ticks skipped: the loop overran its period)"
                if s.get("skipped_ticks") else "")]
    if t.get("intervals"):
        lines.append(f"  host stamp jitter: p50 {t['jitter_p50_ms']:.3f} ms, p99 {t['jitter_p99_ms']:.3f} ms")
    a = s["actuator_board"]
    lines.append(f"  sensor board errors: {errs}; actuator board: {a['acknowledged']} of {a['sent']} set points "
                 f"acknowledged, leaks {a['leaks']}")
    cam = s["camera"]
    lines.append(f"  camera: {cam['frames']} frames, {cam['dropped']} dropped (footage behind), "
                 f"{cam['failed']} failed; footage: markers in {f['with_markers']}, in mm {f['in_mm']}, "
                 f"none {f['no_markers']}, "
                 f"incomplete {f['incomplete_mm']}")
    lines.append(f"  recording: {', '.join(files) or 'none'}")
    return "\n".join(lines)


def run_calibration(args: argparse.Namespace, profile) -> int:
    """The bellows-finger calibration session (see softtwin.pipeline.calibration_session)."""
    # lazy: loads only when the command runs (keeps the CLI's start light)
    from softtwin.pipeline.calibration_session import CalibrationSession, CalibrationSessionConfig
    from softtwin.station.configurations import PlanConfig, SettleConfig, parse_bands

    camera_model_json = None
    if args.camera_model is not None:
        # lazy: pulls in cv2
        from softtwin.camera.model import CameraModel, CameraModelError

        try:
            camera_model_json = CameraModel.load(args.camera_model).to_json()
        except CameraModelError as exc:
            return fail(f"cannot read the camera model {args.camera_model}: {exc}")
    output = args.output or Path("recordings") / f"calibration-{datetime.now(timezone.utc):%Y%m%dT%H%M%SZ}.mcap"
    try:
        lo, sep, hi = args.pressures.partition("-")
        if not sep:
            raise ConfigError(f"--pressures must be LO-HI in board units, got {args.pressures!r}")
        try:
            pressures = (int(lo), int(hi))
        except ValueError:
            raise ConfigError(f"--pressures must be LO-HI in board units, got {args.pressures!r}") from None
        rate = args.rate or (10.0 if args.port else 20.0)
        plan = PlanConfig(kind=args.inputs, count=args.configurations, pressure_range=pressures,
                          angle_bands=parse_bands(args.angles), seed=args.seed)
        settle = SettleConfig(max_s=args.settle_max, hold_s=args.hold_after)
        timeout = args.timeout if args.timeout is not None else min(profile.serial.timeout_s, 0.8 / rate)
        config = CalibrationSessionConfig(output=output, port=args.port, actuator_port=args.actuator_port,
                                          camera=args.camera, camera_model_json=camera_model_json, rate_hz=rate,
                                          camera_every=args.camera_every, plan=plan, settle=settle,
                                          timeout_s=timeout, max_failures=args.max_failures, seed=args.seed)
        bus = bus_config_from_args(args)
        robot = validate_robot_id(args.robot or profile.robot_id)
    except SofttwinError as exc:
        return fail(str(exc))
    return _record_session(
        bus, output, args.json, _progress_calibration,
        lambda session, meta: CalibrationSession(session, profile, robot, config, SchemaRegistry.default(), meta),
        lambda cal: f"session: {profile.name} as {robot}, {plan.count} {plan.kind} configurations from {cal.source}, "
                    f"camera {args.camera}, recording to {output}",
        format_calibration_summary,
        lambda summary: f"the {summary['ended']}" if summary["ended"].endswith("stopped answering") else None)


def _record_session(bus, output: Path, as_json: bool, progress, make, describe, format_summary, failure) -> int:
    """What both kinds of session share: refuse an existing output, open the bus, run until the plan ends or a
    signal, always finalize the recording, print the summary (`format_summary(summary, files)`, or JSON).
    The exit code: 1 when `failure(summary)` names why the run ended early, 2 for a failure before the run."""
    if output.exists() or Path(f"{output}.active").exists():
        return fail(f"{output} already exists; choose another -o name (nothing was overwritten)")
    stop = stop_event_on_signals()
    try:
        session = open_session(bus)
    except BusConfigError as exc:
        return fail(str(exc))
    try:
        try:
            meta = {**host_metadata(), "versions": json.dumps(software_versions()), "command": "softtwin session"}
            runner = make(session, meta)
        except (SofttwinError, OSError) as exc:
            return fail(str(exc))
        print(describe(runner), file=sys.stderr, flush=True)
        try:
            summary = runner.run(stop.is_set, None if as_json else progress)
        finally:
            if sys.stderr.isatty() and not as_json:
                print(file=sys.stderr)
            result = runner.close()
    finally:
        session.close()
    files = [str(f) for f in result.get("files", [])]
    summary["recording"] = {"files": files, "error": result.get("error"),
                            "written": int(result.get("stats", {}).get("written_total", 0))}
    print(json.dumps(summary, indent=2) if as_json else format_summary(summary, files))
    why = failure(summary)
    if why:
        print(f"softtwin: error: {why}; the recording was finalized", file=sys.stderr)
        return 1
    return 0
