"""`softtwin train-lstm FILE.mcap... -o state.onnx`: the learned state model from session recordings."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from softtwin.cli.common import fail
from softtwin.errors import ConfigError
from softtwin.ids import InvalidRobotIdError, validate_robot_id


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("recordings", nargs="+", type=Path, metavar="FILE.mcap",
                   help="session recordings (softtwin session) with sensors/raw and camera/radius")
    p.add_argument("-o", "--output", type=Path, required=True, metavar="state.onnx",
                   help="the LSTM; next to it: .ffnn.onnx (baseline), .card.json, .report.md and plots")
    p.add_argument("--epochs", type=int, default=150, help="training epochs (default 150)")
    p.add_argument("--hidden", type=int, default=32, help="LSTM hidden units (default 32)")
    p.add_argument("--window", type=int, default=50, help="truncated-BPTT window in samples (default 50 = 5 s)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--robot", default=None, help="robot id in the recordings (default: the only one)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    # lazy: loads only when the command runs (keeps the CLI's start light)
    from softtwin.statemodel.dataset import DatasetError
    from softtwin.statemodel.split import SplitConfig
    from softtwin.statemodel.train import TrainConfig, TrainError

    try:
        config = TrainConfig(epochs=args.epochs, hidden=args.hidden, window=args.window, seed=args.seed)
        if args.robot is not None:
            validate_robot_id(args.robot)
    except (ConfigError, InvalidRobotIdError) as exc:
        return fail(str(exc))
    if args.output.suffix != ".onnx":
        return fail(f"-o must name an .onnx file, got {args.output}")
    if args.output.exists() and args.output.is_dir():
        return fail(f"-o {args.output} is a folder; give a file name such as {args.output / 'state.onnx'}")
    # lazy: pulls in onnxruntime
    from softtwin.statemodel.fit import fit, output_paths

    def log(msg: str) -> None:
        print(f"train-lstm: {msg}", file=sys.stderr)

    try:
        card = fit(args.recordings, args.output, config, SplitConfig(), robot=args.robot,
                   progress=not args.no_progress and sys.stderr.isatty(), log=log)
    except (DatasetError, TrainError) as exc:
        return fail(str(exc))
    except OSError as exc:
        return fail(f"{exc.filename or args.output}: {exc.strerror or exc}")
    h = card["held_out"]
    paths = output_paths(args.output)
    for name, e in (("LSTM", h["lstm"]), ("FFNN", h["ffnn"])):
        cam = e["camera"]
        truth = e.get("truth")
        extra = f", vs truth {truth['rmse_per_mm'] * 1e3:.3f}" if truth and truth.get("n") else ""
        print(f"held-out {name}: curvature RMSE {cam['rmse_per_mm'] * 1e3:.3f} 1/m vs camera{extra} "
              f"({cam['n']} samples)")
    print(("LSTM beats FFNN" if card["lstm_beats_ffnn"] else "LSTM does NOT beat FFNN") + " on the held-out block")
    print(f"wrote {paths['lstm']}, {paths['ffnn'].name}, {paths['card'].name}, {card['report']} (+ plots)")
    return 0
