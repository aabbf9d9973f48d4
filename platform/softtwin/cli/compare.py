"""`softtwin compare FILE.mcap...`: errors of the reconstruction against ground truth, and a report."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from softtwin.compare.run import TRUTH_CHOICES, CompareOptions, run_compare
from softtwin.compare.tracks import PREDICTION_STREAMS, CompareError
from softtwin.errors import ConfigError
from softtwin.ids import InvalidRobotIdError


def _seconds(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number of seconds: {text!r}") from None
    if v != v or v in (float("inf"), float("-inf")):
        raise argparse.ArgumentTypeError(f"not a finite number of seconds: {text!r}")
    return v


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("files", nargs="+", type=Path, metavar="FILE.mcap",
                   help="recording files, session manifests or folders (a split session is one timeline)")
    p.add_argument("--robot", help="the robot to compare (default: the only one in the recording)")
    p.add_argument("-o", "--output", type=Path, default=Path("report"), help="report folder (default: report/)")
    p.add_argument("--prediction", default="auto", choices=("auto",) + PREDICTION_STREAMS,
                   help="reconstruction stream (default: reprocessed/markers if present, else markers)")
    p.add_argument("--truth", default="auto", choices=TRUTH_CHOICES,
                   help="truth: sim (truth/markers), footage (footage/markers_mm), video (--video); "
                        "default: the video if given, else the first present")
    p.add_argument("--video", type=Path, metavar="V.mp4", help="footage file without stamps as the truth")
    off = p.add_mutually_exclusive_group()
    off.add_argument("--video-offset", type=_seconds, metavar="S",
                     help="recording time of the video's first frame, in s after the first reconstruction stamp")
    off.add_argument("--auto-offset", action="store_true",
                     help="estimate the video offset by cross-correlating the motion in both")
    p.add_argument("--max-offset", type=_seconds, default=30.0, metavar="S",
                   help="largest offset --auto-offset searches, either way (default 30 s)")
    p.add_argument("--camera-model", type=Path, metavar="FILE.json",
                   help="camera model (intrinsics + actuator plane) to turn video pixels into mm "
                        "(default: the one recorded with the session, or the virtual camera's); also the one a "
                        "pixel model of --shuffled-control maps its markers to mm with")
    p.add_argument("--shuffled-control", action="store_true",
                   help="also run the recording's model on shuffled sensor channels, as a wrong model to compare with")
    p.add_argument("--model", type=Path, help="ONNX model for the control (default: the one attached to the recording)")
    p.add_argument("--profile", help="robot profile (default: the one the recording names)")
    p.add_argument("--max-gap-ms", type=float, default=20.0,
                   help="pair a truth sample only with reconstructions at most this far (default 20 ms)")
    p.add_argument("--no-rrd", action="store_true", help="do not write report/compare.rrd (the errors for Rerun)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _fail(msg: str) -> int:
    print(f"softtwin compare: {msg}", file=sys.stderr)
    return 2


def format_summary(summary: dict, folder: Path) -> str:
    lines = [f"compare: robot {summary['robot']}, {summary['prediction']} vs {summary['truth'] or 'no truth'}"]
    if "auto_offset" in summary:
        a = summary["auto_offset"]
        lines.append(f"  video offset (estimated): {a['offset_s']:.4f} s, correlation {a['correlation']:.3f}")
    elif "video_offset_s" in summary:
        lines.append(f"  video offset (given): {summary['video_offset_s']:.4f} s")
    lines.append(f"  {'comparison':<26} {'pairs':>6} {'marker RMSE':>12} {'p95':>8} {'tip RMSE':>10} "
                 f"{'curve mean':>11}")

    def f(v) -> str:
        return "-" if v is None else f"{v:.3f}"

    for c in summary["comparisons"]:
        lines.append(f"  {c['label'][:26]:<26} {c['pairs']:>6} {f(c['markers']['rmse']):>12} "
                     f"{f(c['markers']['p95']):>8} "
                     f"{f(c['tip']['rmse']):>10} {f(c['curve_mean']['mean']):>11}   (mm)")
    if summary.get("bins"):
        lines.append("  by difficulty (the virtual actuator's state at each truth frame): " + ", ".join(
            f"{name} {f(b['rmse'])} mm ({b['frames']} frames)" for name, b in summary["bins"].items()))
    if summary.get("variants"):
        lines += format_variants(summary["variants"])
    for note in summary["notes"]:
        lines.append(f"  note: {note}")
    lines.append(f"  {summary['verdict']}")
    lines.append(f"report: {folder / 'index.html'}")
    return "\n".join(lines)


def format_variants(variants: list[dict]) -> list[str]:
    """The variants side by side: markers from the armature by forward kinematics, bones against the truth."""
    def f(part: dict | None, key: str = "rmse") -> str:
        return "-" if not part or part.get(key) is None else f"{part[key]:.3f}"

    lines = ["", "  variants (armature -> markers by forward kinematics; bones vs truth/armature, moving bones):",
             f"  {'variant':<32} {'stream':<22} {'pairs':>6} {'marker RMSE':>12} {'tip RMSE':>9} "
             f"{'bone pos RMSE':>14} {'bone orient RMSE':>17}"]
    for v in variants:
        pairs = v.get("marker_pairs", v.get("bone_pairs", 0))
        lines.append(f"  {v['label'][:32]:<32} {v['stream'][:22]:<22} {pairs:>6} {f(v.get('markers')):>9} mm "
                     f"{f(v.get('tip')):>6} mm {f(v.get('bone_position_mm')):>11} mm "
                     f"{f(v.get('bone_orientation_deg')):>13} deg")
    return lines + [""]


def run(args: argparse.Namespace) -> int:
    # lazy: loads only when the command runs (keeps the CLI's start light)
    from softtwin.compare.report import write_report

    try:
        options = CompareOptions(robot=args.robot, prediction=args.prediction, truth=args.truth, video=args.video,
                                 video_offset_s=args.video_offset, auto_offset=args.auto_offset,
                                 max_offset_s=args.max_offset, camera_model=args.camera_model,
                                 control=args.shuffled_control, model=args.model, profile=args.profile,
                                 max_gap_ms=args.max_gap_ms)
    except (ConfigError, InvalidRobotIdError) as exc:
        return _fail(str(exc))
    for f in args.files:
        if not f.exists():
            return _fail(f"{f}: no such file")
    if args.output.exists() and not args.output.is_dir():
        return _fail(f"{args.output}: exists and is not a folder")
    say = (lambda m: None) if args.json else (lambda m: print(m, file=sys.stderr))
    try:
        result = run_compare(list(args.files), options, progress=not args.no_progress and not args.json, say=say)
    except CompareError as exc:
        return _fail(str(exc))
    try:
        summary = write_report(result, list(args.files), args.output)
        if not args.no_rrd and result.comparisons:
            # lazy: loads only when the command runs (keeps the CLI's start light)
            from softtwin.compare.rerun_log import log_errors

            session_id = result.tracks.session.get("session_id") if result.tracks else None
            log_errors(result, args.output / "compare.rrd", recording_id=session_id or None)
    except OSError as exc:
        return _fail(f"cannot write the report in {args.output}: {exc.strerror or exc}")
    print(json.dumps(summary, indent=2) if args.json else format_summary(summary, args.output))
    return 0 if result.comparisons else 1
