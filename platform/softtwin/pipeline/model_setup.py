"""Getting a calibrated model for a profile: train it on the virtual actuator when none exists."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable

import numpy as np

from softtwin.model.dataset import save_dataset
from softtwin.model.unit_facts import marker_s_from_meta
from softtwin.profiles import RobotProfile
from softtwin.sim.dataset import make_calibration_dataset
from softtwin.sim.kinematics import Kinematics


def bone_error_fn(profile: RobotProfile, marker_s_mm: tuple[float, ...] | None = None
                  ) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """(predicted markers (N, 2M), true bellow angles (N, n)) -> bone position errors (N, bones) in mm.

    Predicted bones come from the shape stage on the predicted markers (placed from `marker_s_mm`, the
    arc lengths measured on the unit, as the live stage does; None: the nominal ones); true bones from
    the virtual actuator's kinematics at the bones' rest arc lengths.
    """
    # lazy: pulls in scipy
    from softtwin.shape.stage import ShapeCore

    shape = ShapeCore(profile, marker_s_mm=marker_s_mm).core
    kin = Kinematics(profile)
    rest_s = np.array([b.rest_s_mm for b in profile.bones])
    dims = profile.markers.dims

    def errors(pred: np.ndarray, angles: np.ndarray) -> np.ndarray:
        truth, _ = kin.positions_at(angles, rest_s)
        out = np.empty((pred.shape[0], len(rest_s)))
        for i, row in enumerate(pred):
            bones = shape.solve(row.reshape(-1, dims)).bone_positions_mm[:, :2]
            out[i] = np.linalg.norm(bones - truth[i], axis=1)
        return out
    return errors


def how_to_make(profile: RobotProfile, model_path: Path) -> str:
    """The commands that make the model a run is missing (for the one-line error)."""
    return (f"make one with `softtwin demo --profile {profile.name}` (trains it on the virtual actuator, ~30 s), or "
            f"`softtwin dataset --profile {profile.name} -o cal.npz` then `softtwin calibrate cal.npz -o {model_path}`")


def ensure_model(profile: RobotProfile, model_path: Path, n: int = 1000, seed: int = 0,
                 say: Callable[[str], None] = print) -> tuple[Path, dict]:
    """The model at `model_path`; trained on a fresh virtual-actuator dataset first if missing."""
    # lazy: pulls in scipy
    from softtwin.model.calibrate import CalibrationConfig, calibrate, card_path_for, load_card, write_model

    model_path = Path(model_path)
    if model_path.exists():
        card = card_path_for(model_path)
        return model_path, (load_card(card) if card.exists() else {})
    say(f"no model at {model_path}: generating {n} calibration samples on the virtual actuator ...")
    ds = make_calibration_dataset(profile, n=n, seed=seed)
    data_path = model_path.with_suffix(".dataset.npz")
    save_dataset(data_path, ds)
    say(f"training the {profile.sensors.n_inputs}-10-{ds.targets.shape[1]} network "
        f"(Levenberg-Marquardt + Bayesian regularisation) ...")
    bones = bone_error_fn(profile, marker_s_from_meta(ds.meta, profile))
    result = calibrate(ds, CalibrationConfig(seed=seed), bone_error=bones, dataset_path=data_path)
    model_path.parent.mkdir(parents=True, exist_ok=True)
    model, card_path = write_model(result, model_path)
    card = load_card(card_path)
    say(f"evaluating on {HOLDOUT_N} fresh configurations (seed {seed + 1}, with obstacle contact) ...")
    card["holdout"] = holdout_errors(profile, result.network, seed + 1)
    card_path.write_text(json.dumps(card, indent=2) + "\n")
    return model, card


HOLDOUT_N = 200


def holdout_errors(profile: RobotProfile, network, seed: int, n: int = HOLDOUT_N) -> dict:
    """Marker and bone errors on configurations the network never saw, split by obstacle contact."""
    # lazy: pulls in scipy
    from softtwin.model.calibrate import evaluate_dataset

    ds = make_calibration_dataset(profile, n=n, seed=seed)
    res = evaluate_dataset(network, ds, bone_error=bone_error_fn(profile, marker_s_from_meta(ds.meta, profile)))
    res["n"] = n
    res["seed"] = seed
    res["contact_samples"] = int(ds.contact.sum()) if ds.contact is not None else 0
    return res
