"""`softtwin dataset`: a calibration dataset (input of `softtwin calibrate`): sampled from the virtual
actuator, or, with `--from`, labelled from the footage of recorded calibration sessions."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

from softtwin.cli.common import fail
from softtwin.errors import ConfigError
from softtwin.model.dataset import DatasetError, save_dataset
from softtwin.profiles import ProfileError, load_profile


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("-o", "--output", type=Path, required=True, help="dataset file (.npz)")
    p.add_argument("--profile", default="bellows-finger", help="built-in profile name or a TOML file")
    p.add_argument("-n", "--samples", type=int, default=1000, help="random configurations (default 1000)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--obstacle-fraction", type=float, default=0.3,
                   help="share of configurations with an obstacle in the way (default 0.3)")
    p.add_argument("--unit", type=int, default=None,
                   help="seed of the simulated print (default: the built-in unit 2018): calibrate on one unit, "
                        "evaluate on another")
    rec = p.add_argument_group("labels from recorded sessions (--from)")
    rec.add_argument("--from", dest="sources", nargs="+", type=Path, default=None, metavar="FILE.mcap",
                     help="calibration sessions (softtwin session --profile bellows-finger): each sensor frame "
                          "labelled with the footage markers in mm of the same instant")
    rec.add_argument("--labels", choices=("footage", "truth"), default="footage",
                     help="footage/markers_mm (default), or truth/markers of a session on the virtual rig")
    rec.add_argument("--pairing", choices=("interpolate", "nearest"), default="interpolate",
                     help="interpolate between the footage frames around a sensor frame (default), or take the "
                          "nearest")
    rec.add_argument("--tolerance-ms", type=float, default=60.0,
                     help="farthest footage frame a sensor frame is paired with (default 60 ms)")
    rec.add_argument("--max-speed", type=float, default=20.0, metavar="MM_S",
                     help="drop frames where a marker moves faster than this (default 20 mm/s)")
    rec.add_argument("--robot", default=None, help="robot id in the recordings (default: the only one)")


def run(args: argparse.Namespace) -> int:
    # lazy: loads only when the command runs (keeps the CLI's start light)
    from softtwin.sim.dataset import make_calibration_dataset

    if args.output.suffix != ".npz":
        return fail("the dataset file must end in .npz")
    if args.sources:
        return run_from_recordings(args)
    if args.samples < 1 or not 0 <= args.obstacle_fraction <= 1:
        return fail("--samples must be >= 1 and --obstacle-fraction within [0, 1]")
    try:
        profile = load_profile(args.profile).require_bellows("softtwin dataset")
    except ProfileError as exc:
        return fail(str(exc))
    with tqdm(total=args.samples, desc="configurations", unit="cfg", file=sys.stderr,
              disable=not sys.stderr.isatty()) as bar:
        ds = make_calibration_dataset(profile, n=args.samples, seed=args.seed,
                                      obstacle_fraction=args.obstacle_fraction, unit=args.unit,
                                      progress=lambda i, n: bar.update(1))
    try:
        save_dataset(args.output, ds)
    except OSError as exc:
        return fail(f"cannot write {args.output}: {exc}")
    contact = int(ds.contact.sum()) if ds.contact is not None else 0
    print(f"{args.output}: {len(ds)} configurations ({contact} in contact), {ds.inputs.shape[1]} inputs, "
          f"{ds.targets.shape[1]} marker coordinates, {len(ds.pose_names)} pose parameters; sha256 {ds.sha256()[:16]}")
    return 0


def run_from_recordings(args: argparse.Namespace) -> int:
    # lazy: pulls in cv2
    from softtwin.footage.dataset import dataset_from_recordings
    from softtwin.footage.labels import REASONS, PairingConfig

    try:
        profile = load_profile(args.profile).require_bellows("softtwin dataset --from")
        config = PairingConfig(mode=args.pairing, tolerance_ns=int(args.tolerance_ms * 1e6),
                               max_speed_mm_s=args.max_speed)
        ds, report = dataset_from_recordings(args.sources, profile, labels=args.labels, robot=args.robot,
                                             config=config)
    except (ProfileError, DatasetError, ConfigError) as exc:
        return fail(str(exc))
    try:
        save_dataset(args.output, ds)
    except OSError as exc:
        return fail(f"cannot write {args.output}: {exc}")
    t = report["totals"]
    dropped = t["sensor_frames"] - t["kept"]
    print(f"{args.output}: {t['kept']} of {t['sensor_frames']} sensor frames kept, labels from {args.labels} "
          f"({len(np.unique(ds.configuration))} configurations, {len(report['files'])} session(s)); "
          f"sha256 {ds.sha256()[:16]}")
    print(f"  dropped {dropped}: " + ", ".join(f"{k.replace('_', ' ')} {t[k]}" for k in REASONS))
    for f in report["files"]:
        c = f["pairing"]
        print(f"  {f['path']}: session {f['session_id'][:12] or '?'}, {f['sensor_frames']} frames, "
              f"{f['label_frames']} label frames, {f['configurations']} configurations, kept {c['kept']}")
    return 0
