"""The `softtwin` command: one CLI, a sub-command per job, `--help` on each."""

from __future__ import annotations

import argparse
import sys

from softtwin.cli import common
from softtwin.errors import SofttwinError


def build_parser() -> argparse.ArgumentParser:
    # lazy: pulls in cv2, scipy
    from softtwin.cli import (
        analyze,
        bench,
        calibrate,
        camera,
        compare,
        dataset,
        emulate_board,
        emulate_station,
        footage,
        gateway,
        info,
        pipeline,
        record,
        recover,
        replay,
        reprocess,
        router,
        session,
        train_lstm,
        view,
    )

    parser = argparse.ArgumentParser(
        prog="softtwin", description="Live, recordable and replayable 3D twins of sensorized soft robots.")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    commands = (
        ("demo", pipeline.add_demo_arguments, pipeline.run_demo,
         "the main job: virtual actuator -> calibrated network -> shape -> skin, recorded, with a summary"),
        ("run", pipeline.add_run_arguments, pipeline.run,
         "run the source and every stage for one robot in one process"),
        ("stage", pipeline.add_stage_arguments, pipeline.run_stage, "run one stage (or the source) alone, same keys"),
        ("record", record.add_arguments, record.run, "record Zenoh keys to MCAP (crash-safe, split, remote control)"),
        ("replay", replay.add_arguments, replay.run,
         "put a recording back on the bus (rate, seek, loop, remote control)"),
        ("info", info.add_arguments, info.run, "channels, counts, rates, duration, metadata and drops of a recording"),
        ("recover", recover.add_arguments, recover.run,
         "finalize a truncated or .active recording into an indexed copy"),
        ("reprocess", reprocess.add_arguments, reprocess.run,
         "rerun the stage cores over a recording (new model), no bus"),
        ("dataset", dataset.add_arguments, dataset.run,
         "write a calibration dataset from the virtual actuator (sensor counts + true markers and pose)"),
        ("calibrate", calibrate.add_calibrate_arguments, calibrate.run_calibrate,
         "train the sensor-to-marker network (LM + Bayesian regularisation) and export ONNX"),
        ("import-matlab", calibrate.add_import_arguments, calibrate.run_import,
         "convert a MATLAB-exported network (JSON) to ONNX"),
        ("emulate-board", emulate_board.add_arguments, emulate_board.run,
         "emulate the 2018 sensor board on a pseudo-terminal (no hardware needed)"),
        ("emulate-station", emulate_station.add_arguments, emulate_station.run,
         "emulate the pressure station (flex finger) on a pseudo-terminal (no hardware needed)"),
        ("camera", camera.add_arguments, camera.run,
         "camera tools: calibrate intrinsics and distortion from checkerboard images"),
        ("view", view.add_arguments, view.run,
         "a recording in Rerun: --save an .rrd with the blueprint, or spawn a viewer"),
        ("compare", compare.add_arguments, compare.run,
         "errors of the reconstruction against ground truth (sim, footage or a video), with a report"),
        ("footage", footage.add_arguments, footage.run,
         "ground truth from footage: red marker centres of still images (pixels, ordered along the strip)"),
        ("gateway", gateway.add_arguments, gateway.run,
         "armature poses from Zenoh to MQTT for headsets (Unity/HoloLens): JSON or binary, retained rig and status"),
        ("session", session.add_arguments, session.run,
         "pressure station session: reference sequence, every modality sampled at 10 Hz by request, recorded to MCAP"),
        ("train-lstm", train_lstm.add_arguments, train_lstm.run,
         "learned state model: LSTM from pressure and strain history to curvature, vs a feed-forward baseline, ONNX"),
        ("analyze", analyze.add_arguments, analyze.run,
         "a station session: outliers removed per modality (Hampel), modalities over time, hysteresis loops, CSV/HTML"),
        ("router", router.add_arguments, router.run,
         "a Zenoh router: hosts (robot, compute, storage) meet through it; prints its locators, peers joining"),
        ("bench", bench.add_arguments, bench.run, "benchmarks with figures (record, codec, network, skinning)"),
    )
    for name, add_arguments, run, help_text in commands:
        p = sub.add_parser(name, help=help_text, description=help_text)
        add_arguments(p)
        p.set_defaults(run=run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    common.setup_logging(args.verbose)
    try:
        return args.run(args)
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        return 0
    except SofttwinError as exc:
        print(f"softtwin {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"softtwin {args.command}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
