"""`softtwin reprocess IN.mcap [...] --model M.onnx -o OUT.mcap`: rerun the stage cores over a recording."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from softtwin.cli.common import fail, host_metadata


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("inputs", nargs="+", type=Path, metavar="IN",
                   help="recording(s): .mcap files, a split-session manifest NAME.session.json, or a folder")
    p.add_argument("--model", type=Path, default=None,
                   help="ONNX model of the ffnn stage (needed when the stages start at ffnn); an end-to-end model "
                        "(calibrate --end-to-end) runs in the pose stage instead of ffnn,shape")
    p.add_argument("--camera-model", type=Path, default=None, metavar="CAM.json",
                   help="camera model (`softtwin camera model`) a pixel model's markers are mapped to mm with")
    p.add_argument("-o", "--output", type=Path, required=True,
                   help="new recording: the original streams plus softtwin/<robot>/reprocessed/...")
    p.add_argument("--profile", default=None,
                   help="built-in profile name or a TOML file (default: the one the recording names)")
    p.add_argument("--robot", default=None, help="robot id (default: the one robot with the input stream)")
    p.add_argument("--stages", default="ffnn,shape,skin",
                   help="a run of the chain ffnn,shape,skin,viz (default the first three; e.g. shape,skin starts at "
                        "the recorded markers; viz alone adds the ROS 2 visualisation streams to an older recording)")
    p.add_argument("--mesh-vertices", type=int, default=None,
                   help="procedural mesh density for skin (default: the recording's, else the profile's)")
    p.add_argument("--mesh-rate", type=float, default=30.0, metavar="HZ",
                   help="maximum mesh rate in sensor time (default 30, as live)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print the report as JSON")


def run(args: argparse.Namespace) -> int:
    # lazy: loads only when the command runs (keeps the CLI's start light)
    from softtwin.pipeline.reprocess import ReprocessError, reprocess

    if args.mesh_vertices is not None and args.mesh_vertices < 100:
        return fail("--mesh-vertices must be at least 100")
    if args.mesh_rate <= 0:
        return fail("--mesh-rate must be positive")
    try:
        report = reprocess(args.inputs, args.model, args.output, profile=args.profile, robot=args.robot,
                           stages=args.stages, progress=not args.no_progress and sys.stderr.isatty(),
                           mesh_vertices=args.mesh_vertices, mesh_rate_hz=args.mesh_rate,
                           camera_model=args.camera_model, metadata={**host_metadata(), "command": " ".join(sys.argv)})
    except ReprocessError as exc:
        return fail(str(exc))
    except OSError as exc:
        return fail(f"{type(exc).__name__}: {exc}")
    if args.json:
        print(json.dumps(report.as_dict(), indent=2))
    else:
        print(format_report(report))
    return 0


def format_report(r) -> str:
    lines = [f"reprocessed {r.input_frames} {r.input_key} frames of {', '.join(map(str, r.sources))} "
             f"in {r.seconds:.2f} s ({r.frames_per_s:.0f} frames/s; {r.messages_read} messages copied unchanged)",
             f"stages {' -> '.join(r.stages)}; profile {r.profile}, robot {r.robot}"
             + (f"; model {r.model} (sha256 {r.model_sha256[:12]})" if r.model else ""),
             "", f"{'stage':<6} {'in':>8} {'out':>8} {'no out':>8} {'errors':>7} {'step mean':>10}"]
    for t in r.tallies.values():
        lines.append(f"{t.name:<6} {t.input:>8} {t.output:>8} {t.no_output:>8} {t.errors:>7} "
                     f"{t.step_s / max(t.input, 1) * 1e6:>8.1f}us")
    ffnn = r.tallies.get("ffnn")
    if ffnn is not None and ffnn.details.get("out_of_range"):
        lines.append(f"sensor frames rejected as outliers by ffnn: {ffnn.details['out_of_range']}")
    if r.decode_errors:
        lines.append(f"undecodable input frames: {r.decode_errors}")
    if r.refused_type_change:
        lines.append(f"samples not copied (another type than their channel's, see the log): {r.refused_type_change}")
    first = next(iter(r.tallies.values()), None)
    if first is not None and first.input and not first.output:
        lines.append(f"warning: stage {first.name} produced nothing from {first.input} frames: "
                     f"check --profile and --model")
    lines.append("")
    lines.append("new streams: " + ", ".join(f"softtwin/{r.robot}/reprocessed/{s} ({n})"
                                             for s, n in r.written_new.items()))
    lines.append(f"output: {', '.join(map(str, r.files))}")
    return "\n".join(lines)
