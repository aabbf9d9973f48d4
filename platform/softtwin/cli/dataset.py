"""`softtwin dataset`: a calibration dataset from the virtual actuator (input of `softtwin calibrate`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tqdm import tqdm

from softtwin.cli.common import fail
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


def run(args: argparse.Namespace) -> int:
    from softtwin.model.dataset import save_dataset
    from softtwin.sim.dataset import make_calibration_dataset

    if args.output.suffix != ".npz":
        return fail("the dataset file must end in .npz")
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
