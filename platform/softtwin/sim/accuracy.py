"""How well can markers be reconstructed from the virtual actuator's counts? Baselines beside the network.

`accuracy_report(profile, AccuracyConfig())` generates a calibration set of unit A, fresh held-out
configurations of unit A, of unit B (another print), and a short recalibration set of unit B; it fits
linear least squares, ridge, nearest neighbours, a quadratic ridge and the 16-10-12 network
(`softtwin.model.calibrate`) and scores each on marker RMSE (moving markers) and on the distance of
the dense truth curve to the spline the shape stage fits through the predicted markers (so the
error between markers counts), per difficulty bin (free, contact, load). Run it as
`python -m softtwin.sim.accuracy` (JSON on stdout); the figures in docs/sim.md come from it.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass

import numpy as np

from softtwin.model.dataset import Dataset
from softtwin.profiles.profile import RobotProfile, load_profile
from softtwin.sim.actuator import SimConfig
from softtwin.sim.dataset import make_calibration_dataset
from softtwin.sim.kinematics import Kinematics


@dataclass(frozen=True)
class AccuracyConfig:
    train_n: int = 1000
    test_n: int = 200
    recal_n: int = 40
    seed: int = 0
    unit_a: int = 2018
    unit_b: int = 7
    ridge_alphas: tuple[float, ...] = (1e-8, 1e-6, 1e-5, 1e-4, 1e-3, 1e-2)
    """Ridge strengths tried (on inputs scaled to [-1, 1]); the best on a held-back fifth of the training set
    is used."""
    knn_k: int = 5
    recal_weight: int = 10
    """How often each unit-B configuration is repeated when the fit is redone with them."""
    network: bool = True


class _Scaled:
    """Inputs to [-1, 1] with the training set's range (every baseline sees the same features)."""

    def __init__(self, x: np.ndarray) -> None:
        self.lo, self.hi = x.min(0), x.max(0)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return 2 * (x - self.lo) / np.maximum(self.hi - self.lo, 1e-9) - 1


def _quadratic(z: np.ndarray) -> np.ndarray:
    iu = np.triu_indices(z.shape[1])
    return np.c_[z, (z[:, :, None] * z[:, None, :])[:, iu[0], iu[1]]]


def fit_baselines(x: np.ndarray, y: np.ndarray, config: AccuracyConfig) -> dict:
    """Name -> predict(x) for the four baselines, fitted on (x, y)."""
    sc = _Scaled(x)
    z = sc(x)

    def lsq(f, alpha):
        a = np.c_[np.ones(len(f)), f]
        reg = alpha * len(f) * np.eye(a.shape[1])
        reg[0, 0] = 0.0
        return np.linalg.solve(a.T @ a + reg, a.T @ y)

    def best_alpha(f):
        n_val = len(f) // 5
        fv, ft = np.c_[np.ones(n_val), f[:n_val]], f[n_val:]
        a = np.c_[np.ones(len(ft)), ft]

        def val_error(alpha):
            reg = alpha * len(ft) * np.eye(a.shape[1])
            reg[0, 0] = 0.0
            w = np.linalg.solve(a.T @ a + reg, a.T @ y[n_val:])
            return float(((fv @ w - y[:n_val]) ** 2).mean())
        return min(config.ridge_alphas, key=val_error)

    w_lin = lsq(z, 1e-12)
    w_ridge = lsq(z, best_alpha(z))
    zq = _quadratic(z)
    w_quad = lsq(zq, best_alpha(zq))

    def knn(xq):
        zq = sc(xq)
        d = ((zq[:, None, :] - z[None]) ** 2).sum(-1)
        idx = np.argsort(d, axis=1)[:, : config.knn_k]
        w = 1.0 / (np.sqrt(np.take_along_axis(d, idx, 1)) + 1e-6)
        return (y[idx] * w[..., None]).sum(1) / w.sum(1, keepdims=True)

    return {"linear": lambda xq: np.c_[np.ones(len(xq)), sc(xq)] @ w_lin,
            "ridge": lambda xq: np.c_[np.ones(len(xq)), sc(xq)] @ w_ridge,
            "nearest_neighbour": knn,
            "quadratic": lambda xq: np.c_[np.ones(len(xq)), _quadratic(sc(xq))] @ w_quad}


def _curve_distance(profile: RobotProfile, pred: np.ndarray, shapes, marker_s_mm: np.ndarray) -> np.ndarray:
    """Per sample: RMS distance of the dense truth between the first and last marker to the spline
    the shape stage fits through the predicted markers."""
    # lazy: pulls in scipy
    from softtwin.shape import ArmatureSolver

    core = ArmatureSolver(profile)
    dims = profile.markers.dims
    out = np.empty(len(pred))
    for i, (row, shape) in enumerate(zip(pred, shapes)):
        poly = core.solve(row.reshape(-1, dims)).sample_points_mm[:, :2]
        s = shape.layer_s_mm
        keep = (s >= marker_s_mm[0]) & (s <= marker_s_mm[-1])
        pts = shape.layer_mm[keep]
        a, d = poly[:-1], np.diff(poly, axis=0)
        w = pts[:, None, :] - a[None]
        t = np.clip((w * d).sum(-1) / np.maximum((d * d).sum(-1), 1e-12), 0, 1)
        e = w - t[..., None] * d
        out[i] = np.sqrt((np.sqrt((e * e).sum(-1)).min(1) ** 2).mean())
    return out


def score(profile: RobotProfile, pred: np.ndarray, ds: Dataset, shapes, marker_s_mm, bins: dict) -> dict:
    dims = profile.markers.dims
    err = (pred - ds.targets).reshape(len(ds), -1, dims)
    moving = [i for i in range(profile.markers.count) if i not in profile.markers.fixed]
    per = np.sqrt((err[:, moving] ** 2).sum(-1))
    curve = _curve_distance(profile, pred, shapes, marker_s_mm)
    sample = np.sqrt((per ** 2).mean(1))
    out = {"marker_rmse_mm": float(np.sqrt((per ** 2).mean())), "curve_rms_mm": float(np.sqrt((curve ** 2).mean())),
           "tip_marker_rmse_mm": float(np.sqrt((per[:, -1] ** 2).mean())),
           "sample_p50_mm": float(np.median(sample)), "sample_p95_mm": float(np.percentile(sample, 95)),
           "curve_p50_mm": float(np.median(curve))}
    for name, mask in bins.items():
        if mask.any():
            out[f"{name}_marker_rmse_mm"] = float(np.sqrt((per[mask] ** 2).mean()))
            out[f"{name}_n"] = int(mask.sum())
    worst = int(np.argmax(per.mean(1)))
    out["worst"] = {"index": worst, "mean_marker_error_mm": float(per[worst].mean()),
                    "contact": bool(ds.contact[worst]), "load": None if not shapes[worst].loads else
                    {"kind": shapes[worst].loads[0].kind, "force_n": round(shapes[worst].loads[0].total_n, 3)},
                    "bellow_angles_rad": [round(float(v), 3) for v in ds.pose_targets[worst]]}
    return out


def _bins(profile: RobotProfile, ds: Dataset, shapes) -> dict:
    """Free (no load, no contact), load (no contact), contact, extreme (total bend over 75 % of the design's)."""
    a = profile.actuator
    load = np.array([bool(s.loads) for s in shapes])
    contact = np.asarray(ds.contact, dtype=bool)
    extreme = ds.pose_targets.sum(1) > 0.75 * a.bellows * a.max_bend_rad_per_bellow
    return {"free": ~load & ~contact, "contact": contact, "load": load & ~contact, "extreme": extreme}


def accuracy_report(profile: RobotProfile, config: AccuracyConfig = AccuracyConfig(), say=lambda m: None) -> dict:

    c = config
    base = SimConfig()

    def data(n, seed, unit):
        shapes: list = []
        ds = make_calibration_dataset(profile, n=n, seed=seed, config=base.for_unit(unit), shapes_out=shapes)
        return ds, shapes

    say("generating datasets ...")
    train, _ = data(c.train_n, c.seed, c.unit_a)
    test_a, sh_a = data(c.test_n, c.seed + 1, c.unit_a)
    test_b, sh_b = data(c.test_n, c.seed + 2, c.unit_b)
    recal, _ = data(c.recal_n, c.seed + 3, c.unit_b)
    ms_a = Kinematics(profile, base.for_unit(c.unit_a).bend).marker_s_mm
    ms_b = Kinematics(profile, base.for_unit(c.unit_b).bend).marker_s_mm
    rep = np.repeat(np.arange(len(recal)), c.recal_weight)
    x_re = np.r_[train.inputs, recal.inputs[rep]]
    y_re = np.r_[train.targets, recal.targets[rep]]
    models = fit_baselines(train.inputs, train.targets, c)
    models_re = fit_baselines(x_re, y_re, c)
    if c.network:
        # lazy: pulls in scipy
        from softtwin.model.calibrate import CalibrationConfig, calibrate

        say("training the network on unit A ...")
        net = calibrate(train, CalibrationConfig(seed=c.seed)).network
        models["network"] = net.forward
        say("training the network on unit A + the unit-B recalibration set ...")
        combined = Dataset(inputs=x_re, targets=y_re, input_names=train.input_names, target_names=train.target_names,
                           pose_targets=np.r_[train.pose_targets, recal.pose_targets[rep]], pose_names=train.pose_names,
                           contact=np.r_[train.contact, recal.contact[rep]], meta={})
        models_re["network"] = calibrate(combined, CalibrationConfig(seed=c.seed)).network.forward
    report = {"config": c.__dict__, "train_n": len(train), "unit_a": {}, "unit_b": {}, "unit_b_recalibrated": {}}
    lo, hi = train.inputs.min(0), train.inputs.max(0)
    report["unit_a_inputs_outside_training_range"] = int(((test_a.inputs < lo) | (test_a.inputs > hi)).any(1).sum())
    report["unit_b_inputs_outside_training_range"] = int(((test_b.inputs < lo) | (test_b.inputs > hi)).any(1).sum())
    for name, f in models.items():
        say(f"scoring {name} ...")
        report["unit_a"][name] = score(profile, f(test_a.inputs), test_a, sh_a, ms_a, _bins(profile, test_a, sh_a))
        report["unit_b"][name] = score(profile, f(test_b.inputs), test_b, sh_b, ms_b, _bins(profile, test_b, sh_b))
        report["unit_b_recalibrated"][name] = score(profile, models_re[name](test_b.inputs), test_b, sh_b, ms_b,
                                                    _bins(profile, test_b, sh_b))
    return report


def main() -> int:
    """The default report as JSON on stdout, progress on stderr (no options: argparse lives in cli/)."""
    rep = accuracy_report(load_profile("bellows-finger"), AccuracyConfig(), say=lambda m: print(m, file=sys.stderr))
    json.dump(rep, sys.stdout, indent=1)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
