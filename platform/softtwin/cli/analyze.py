"""`softtwin analyze FILE.mcap... [-o analysis/]`: outliers removed per modality, hysteresis loops, a report."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from softtwin.errors import ConfigError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("files", nargs="+", type=Path, metavar="FILE.mcap",
                   help="a station session (files, a split session's manifest or folder: one timeline)")
    p.add_argument("-o", "--output", type=Path, default=Path("analysis"), help="report folder (default: analysis/)")
    p.add_argument("--robot", help="the robot to analyse (default: the only one with sensors/raw)")
    p.add_argument("--window", type=int, default=None, metavar="N",
                   help="Hampel window in samples, odd, for every modality (default 7)")
    p.add_argument("--sigmas", type=float, default=None, metavar="K",
                   help="Hampel threshold in robust sigmas for every modality (default 3)")
    p.add_argument("--max-gap-ms", type=float, default=50.0,
                   help="pair camera and sensor samples at most this far apart (default 50 ms)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")


def _fail(msg: str) -> int:
    print(f"softtwin analyze: {msg}", file=sys.stderr)
    return 2


def format_summary(summary: dict, folder: Path) -> str:
    lines = [f"analyze: robot {summary['robot']}, {summary['samples']} samples over {summary['duration_s']:.1f} s, "
             f"{summary['camera_frames']} camera frames"]
    for name, m in summary["modalities"].items():
        lines.append(f"  {name:<10} {m['outliers']:>5} outliers removed of {m['present']} "
                     f"({m['outlier_percent']:.2f} %, Hampel window {m['filter']['window']}, k {m['filter']['k']:g})")
    cs = summary["camera_status"]
    lines.append(f"  camera fits: {cs['ok']} ok, {cs['straight']} straight, {cs['no_fit']} no fit, "
                 f"{cs['degenerate']} degenerate")
    for name, h in summary["hysteresis"].items():
        if h["max_gap"] is None:
            lines.append(f"  {name} loop: not enough samples on both branches")
        else:
            share = ("" if h["max_gap_percent_of_span"] is None
                     else f" ({h['max_gap_percent_of_span']:.1f} % of the span)")
            lines.append(f"  {name} loop: widest gap {h['max_gap']:.4g} at {h['at']:.2f} bar{share}")
    if summary.get("truth"):
        t = summary["truth"]
        lines.append(f"  camera vs truth: RMS {t['raw_rms_per_mm']:.3g} 1/mm raw, "
                     f"{t['cleaned_rms_per_mm']:.3g} cleaned")
    for note in summary["notes"]:
        lines.append(f"  note: {note}")
    lines.append(f"report: {folder / 'index.html'}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    # lazy: loads only when the command runs (keeps the CLI's start light)
    from softtwin.analysis.analyze import AnalysisConfig, analyze
    from softtwin.analysis.load import AnalysisError, load_session
    from softtwin.analysis.report import write_report

    try:
        config = AnalysisConfig.with_overrides(window=args.window, k=args.sigmas, max_pair_gap_ms=args.max_gap_ms)
    except ConfigError as exc:
        return _fail(str(exc))
    if args.output.exists() and not args.output.is_dir():
        return _fail(f"{args.output}: exists and is not a folder")
    try:
        data = load_session(list(args.files), robot=args.robot)
    except AnalysisError as exc:
        return _fail(str(exc))
    result = analyze(data, config)
    try:
        summary = write_report(result, list(args.files), args.output)
    except OSError as exc:
        return _fail(f"cannot write the report in {args.output}: {exc.strerror or exc}")
    print(json.dumps(summary, indent=2) if args.json else format_summary(summary, args.output))
    return 0
