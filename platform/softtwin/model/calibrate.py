"""Calibration: train the network on a dataset, evaluate it, write `model.onnx` and `model.card.json`.

Split (`softtwin.model.split`): rows of a recorded dataset by contiguous blocks of configurations
(or by session), a seeded random 70/15/15 permutation (MATLAB `dividerand`) only for the virtual
actuator's independent rows; the card says which. trainbr trains on the training
part only; validation does not stop training (as MATLAB's trainbr) but picks the best of
`restarts` initialisations. Errors per split:

- `mse_scaled`: mean squared error with targets mapped to [-1, 1] by the training set's mapminmax
  (what trainbr minimises; MATLAB's "standard" normalisation);
- `nmse`: mean over non-constant target columns of MSE / variance of that split's targets
  (0 perfect, 1 as good as predicting the mean);
- markers (targets marker-major `m<i>.x, m<i>.y(, m<i>.z)` in mm): RMSE per marker of the Euclidean
  distance, and overall (RMS over all markers and samples), plus mean and max distance;
- end-to-end (`pose_targets`): RMSE per free pose parameter in its unit;
- bone position error when a `bone_error` function is given and the dataset has pose targets.
"""

from __future__ import annotations

import json
import platform
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Callable

import numpy as np

from softtwin.errors import SofttwinError
from softtwin.model.dataset import Dataset
from softtwin.model.neighbours import KS, NeighboursModel, export_neighbours_onnx, fit_neighbours
from softtwin.model.network import MlpNetwork
from softtwin.model.ridge import ALPHAS, export_ridge_onnx, fit_ridge
from softtwin.model.split import DESCRIPTIONS, METHODS, SplitError, make_split, random_split
from softtwin.model.trainbr import EpochInfo, TrainbrConfig, TrainResult, trainbr
from softtwin.model.unit_facts import card_path_for

CARD_FORMAT = "softtwin.model-card/1"
BoneErrorFn = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""(predicted outputs (N, n_out), pose targets (N, n_pose)) -> bone position errors (N, n_bones) in mm."""


class CalibrationError(SofttwinError, ValueError):
    """A calibration that cannot run (bad split, missing pose targets, ...)."""


@dataclass(frozen=True)
class CalibrationConfig:
    hidden: int = 10
    seed: int = 0
    epochs: int = 1000
    restarts: int = 3
    end_to_end: bool = False
    fractions: tuple[float, float, float] = (0.70, 0.15, 0.15)
    mu: float = 0.005
    mu_dec: float = 0.1
    mu_inc: float = 10.0
    mu_max: float = 1e10
    min_grad: float = 1e-7
    split: str = "auto"

    def __post_init__(self) -> None:
        if self.split not in METHODS:
            raise CalibrationError(f"split must be one of {', '.join(METHODS)}")
        if self.restarts < 1:
            raise CalibrationError("restarts must be >= 1")
        if len(self.fractions) != 3 or min(self.fractions) < 0 or abs(sum(self.fractions) - 1) > 1e-9:
            raise CalibrationError("split fractions must be 3 non-negative numbers summing to 1")
        if self.fractions[0] <= 0:
            raise CalibrationError("the training fraction must be positive")

    def trainbr_config(self, seed: int) -> TrainbrConfig:
        return TrainbrConfig(hidden=self.hidden, epochs=self.epochs, mu=self.mu, mu_dec=self.mu_dec,
                             mu_inc=self.mu_inc, mu_max=self.mu_max, min_grad=self.min_grad, seed=seed)


@dataclass
class CalibrationResult:
    network: MlpNetwork
    training: TrainResult
    restarts: list[dict]
    split: dict[str, np.ndarray]
    errors: dict[str, dict]
    card: dict
    seconds: float
    kind: str = "markers"
    extra: dict = field(default_factory=dict)


# ------------------------------------------------------------------ split
def restart_seed(seed: int, restart: int) -> int:
    """The initialisation seed of restart `restart` (independent streams per restart)."""
    return int(np.random.SeedSequence([int(seed), int(restart)]).generate_state(1, np.uint32)[0])


def split_indices(n: int, seed: int = 0, fractions: tuple[float, float, float] = (0.70, 0.15, 0.15)
                  ) -> dict[str, np.ndarray]:
    """Seeded random train/validation/test indices (sorted within each part)."""
    try:
        return random_split(n, seed, fractions)
    except SplitError as exc:
        raise CalibrationError(str(exc)) from None


# ------------------------------------------------------------------ errors
def marker_groups(names: tuple[str, ...] | list[str]) -> list[tuple[str, list[int]]] | None:
    """[(marker, [column, ...]), ...] when names are marker-major `<marker>.<x|y|z>`, else None."""
    groups: list[tuple[str, list[int]]] = []
    axes_seen: list[str] = []
    for i, name in enumerate(names):
        if "." not in name:
            return None
        marker, axis = name.rsplit(".", 1)
        if axis.lower() not in ("x", "y", "z"):
            return None
        if groups and groups[-1][0] == marker:
            groups[-1][1].append(i)
            axes_seen[-1] += axis.lower()
        else:
            if any(g[0] == marker for g in groups):
                return None
            groups.append((marker, [i]))
            axes_seen.append(axis.lower())
    if not groups or len(set(axes_seen)) != 1 or axes_seen[0] not in ("xy", "xyz"):
        return None
    return groups


def parameter_units(names, meta: dict | None = None) -> list[str]:
    """Unit per pose parameter: `meta["pose_units"]` (list or name -> unit), else `meta["units"]["pose_targets"]`
    (one unit for all, as the virtual actuator's datasets give), else guessed from the name."""
    meta = meta or {}
    given = meta.get("pose_units")
    common = meta.get("units", {}).get("pose_targets") if isinstance(meta.get("units"), dict) else None
    if given is None and isinstance(common, str):
        return [common] * len(names)
    if isinstance(given, list) and len(given) == len(names):
        return [str(u) for u in given]
    if isinstance(given, dict):
        return [str(given.get(n, _guess_unit(n))) for n in names]
    return [_guess_unit(n) for n in names]


def _guess_unit(name: str) -> str:
    leaf = name.rsplit(".", 1)[-1].lower()
    if leaf in ("x", "y", "z") or leaf.endswith("_mm") or leaf in ("tx", "ty", "tz"):
        return "mm"
    if (leaf.endswith("_rad") or leaf in ("angle", "theta", "phi", "psi", "rx", "ry", "rz", "yaw", "pitch", "roll")
            or "angle" in leaf):
        return "rad"
    if leaf.startswith("q") and len(leaf) == 2:
        return "1"  # quaternion component
    return ""


def _predict(model, x: np.ndarray) -> np.ndarray:
    if isinstance(model, MlpNetwork):
        return model.forward(x)
    if hasattr(model, "run_batch"):
        return np.asarray(model.run_batch(x), dtype=np.float64)
    return np.asarray(model(x), dtype=np.float64)


def evaluate(model, inputs: np.ndarray, targets: np.ndarray, *, names, kind: str = "markers",
             target_scaling=None, units: list[str] | None = None, pose_targets: np.ndarray | None = None,
             bone_error: BoneErrorFn | None = None) -> dict:
    """Errors of `model` (an MlpNetwork, a NetworkRuntime or a callable) on one set of samples."""
    x = np.asarray(inputs, dtype=np.float64)
    t = np.asarray(targets, dtype=np.float64)
    n = x.shape[0]
    out: dict = {"n": int(n)}
    if n == 0:
        return out
    pred = _predict(model, x)
    if pred.shape != t.shape:
        raise CalibrationError(f"model outputs {pred.shape} do not match targets {t.shape}")
    e = pred - t
    mse_col = np.mean(e * e, axis=0)
    if target_scaling is None and isinstance(model, MlpNetwork):
        target_scaling = model.output_scaling
    if target_scaling is not None:
        out["mse_scaled"] = float(np.mean((e * target_scaling.gain) ** 2))
    var = np.var(t, axis=0)
    live = var > 1e-12 * max(1.0, float(np.max(np.abs(t))) ** 2)
    out["nmse"] = float(np.mean(mse_col[live] / var[live])) if np.any(live) else float(np.mean(mse_col))
    out["rmse_overall"] = float(np.sqrt(np.mean(mse_col)))
    if kind == "markers":
        groups = marker_groups(list(names))
        if groups is not None:
            d = np.stack([np.linalg.norm(e[:, cols], axis=1) for _, cols in groups], axis=1)  # (N, markers)
            out["marker_rmse_mm"] = {m: float(np.sqrt(np.mean(d[:, k] ** 2))) for k, (m, _) in enumerate(groups)}
            out["marker_rmse_mm_overall"] = float(np.sqrt(np.mean(d ** 2)))
            out["marker_mean_mm"] = float(np.mean(d))
            out["marker_max_mm"] = float(np.max(d))
            out["marker_dims"] = len(groups[0][1])
        else:
            out["rmse_per_output"] = {nm: float(np.sqrt(v)) for nm, v in zip(names, mse_col)}
    else:
        units = units or [""] * len(names)
        out["rmse_per_parameter"] = {nm: {"rmse": float(np.sqrt(v)), "unit": u}
                                     for nm, v, u in zip(names, mse_col, units)}
        groups = marker_groups(list(names))  # bone positions among the pose parameters, if any
        if groups is not None:
            d = np.stack([np.linalg.norm(e[:, cols], axis=1) for _, cols in groups], axis=1)
            out["position_rmse_mm"] = {m: float(np.sqrt(np.mean(d[:, k] ** 2))) for k, (m, _) in enumerate(groups)}
    if bone_error is not None and pose_targets is not None:
        be = np.asarray(bone_error(pred, np.asarray(pose_targets, dtype=np.float64)), dtype=np.float64)
        if be.ndim != 2 or be.shape[0] != n:
            raise CalibrationError(f"bone_error must return (N, n_bones) distances, got {be.shape}")
        out["bone_rmse_mm"] = [float(v) for v in np.sqrt(np.mean(be ** 2, axis=0))]
        out["bone_rmse_mm_overall"] = float(np.sqrt(np.mean(be ** 2)))
        out["bone_max_mm"] = float(np.max(be))
    return out


def evaluate_dataset(model, ds: Dataset, *, end_to_end: bool = False, bone_error: BoneErrorFn | None = None,
                     target_scaling=None) -> dict:
    """Errors on a whole (held-out) dataset, split by contact when the dataset flags it."""
    t, names, kind = _targets(ds, end_to_end)
    units = parameter_units(names, ds.meta) if kind == "pose" else None
    res = {"all": evaluate(model, ds.inputs, t, names=names, kind=kind, units=units, target_scaling=target_scaling,
                           pose_targets=ds.pose_targets, bone_error=bone_error)}
    if ds.contact is not None and ds.contact.any() and (~ds.contact).any():
        for label, mask in (("contact", ds.contact), ("free", ~ds.contact)):
            res[label] = evaluate(model, ds.inputs[mask], t[mask], names=names, kind=kind, units=units,
                                  target_scaling=target_scaling,
                                  pose_targets=None if ds.pose_targets is None else ds.pose_targets[mask],
                                  bone_error=bone_error)
    return res


def _targets(ds: Dataset, end_to_end: bool) -> tuple[np.ndarray, tuple[str, ...], str]:
    if end_to_end:
        if ds.pose_targets is None:
            raise CalibrationError("the dataset has no pose_targets (needed for --end-to-end)")
        return ds.pose_targets, ds.pose_names, "pose"
    return ds.targets, ds.target_names, "markers"


# ------------------------------------------------------------------ calibration
def calibrate(ds: Dataset, config: CalibrationConfig = CalibrationConfig(), *,
              progress: Callable[[int, EpochInfo], bool | None] | None = None,
              on_restart: Callable[[int, dict], None] | None = None,
              bone_error: BoneErrorFn | None = None, dataset_path: str | Path | None = None) -> CalibrationResult:
    """Split, train `restarts` networks, keep the best on validation, evaluate every split, build the card."""
    t_start = time.perf_counter()

    targets, names, kind = _targets(ds, config.end_to_end)
    method, split, split_info = _split_or_fail(ds, config)
    if len(split["train"]) < 2:
        raise CalibrationError(f"the training part has {len(split['train'])} rows; at least 2 are needed")
    tr, va = split["train"], split["validation"]
    units = parameter_units(names, ds.meta) if kind == "pose" else None
    out_units = "mm" if kind == "markers" else ",".join(sorted(set(u for u in units if u))) or ""
    runs: list[tuple[float, TrainResult]] = []
    summaries = []
    for k in range(config.restarts):
        seed_k = restart_seed(config.seed, k)
        cb = None if progress is None else (lambda info, _k=k: progress(_k, info))
        res = trainbr(ds.inputs[tr], targets[tr], config.trainbr_config(seed_k), progress=cb,
                      input_names=ds.input_names, output_names=names, input_units="counts",
                      output_units=out_units, name=f"softtwin-{kind}-{ds.inputs.shape[1]}-{config.hidden}-{len(names)}")
        scaling = res.network.output_scaling
        if len(va):
            e = (res.network.forward(ds.inputs[va]) - targets[va]) * scaling.gain
            val = float(np.mean(e * e))
        else:
            val = res.mse
        summary = {"restart": k, "seed": seed_k, "validation_mse_scaled": val, **res.summary()}
        summaries.append(summary)
        runs.append((val, res))
        if on_restart is not None:
            on_restart(k, summary)
        if res.stop_reason == "stopped":
            break
    best_k = int(np.argmin([v for v, _ in runs]))
    best = runs[best_k][1]
    net = best.network
    errors = {}
    for label, idx in split.items():
        errors[label] = evaluate(net, ds.inputs[idx], targets[idx], names=names, kind=kind, units=units,
                                 pose_targets=None if ds.pose_targets is None else ds.pose_targets[idx],
                                 bone_error=bone_error)
    if ds.contact is not None:
        te = split["test"]
        for label, mask in (("test_contact", ds.contact[te]), ("test_free", ~ds.contact[te])):
            if mask.any():
                idx = te[mask]
                errors[label] = evaluate(net, ds.inputs[idx], targets[idx], names=names, kind=kind, units=units,
                                         pose_targets=None if ds.pose_targets is None else ds.pose_targets[idx],
                                         bone_error=bone_error)
    baselines = _baseline_errors(ds, targets, split, names) if kind == "markers" else {}
    seconds = time.perf_counter() - t_start
    card = {
        "format": CARD_FORMAT,
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "kind": kind,
        "network": {"architecture": "mlp-tanh-linear", "n_inputs": net.n_in, "hidden": net.hidden,
                    "n_outputs": net.n_out, "n_params": net.n_params,
                    "formula": "xp=(x-input.xoffset)*input.gain+input.ymin; a1=tanh(b1+W1@xp); a2=b2+W2@a1; "
                               "y=(a2-output.ymin)/output.gain+output.xoffset",
                    "scaling": "mapminmax to [-1, 1], computed on the training split"},
        "dataset": {"path": str(Path(dataset_path).resolve()) if dataset_path else None,
                    "sha256": ds.sha256(), "samples": len(ds),
                    "contact_samples": None if ds.contact is None else int(ds.contact.sum()),
                    "meta": ds.meta},
        "split": {"method": method, "description": DESCRIPTIONS[method], "seed": config.seed,
                  "fractions": list(config.fractions), "groups": split_info,
                  "sizes": {k: int(len(v)) for k, v in split.items()}},
        "labels": ds.meta.get("labels", "virtual truth" if "sim.dataset" in str(ds.meta.get("generator")) else None),
        "provenance": {k: ds.meta[k] for k in ("sources", "camera_model_sha256", "labels", "pairing") if k in ds.meta},
        "hyperparameters": {"algorithm": "trainbr (Levenberg-Marquardt + Bayesian regularisation, MacKay)",
                            "hidden": config.hidden, "epochs": config.epochs, "restarts": config.restarts,
                            "mu": config.mu, "mu_dec": config.mu_dec, "mu_inc": config.mu_inc,
                            "mu_max": config.mu_max, "min_grad": config.min_grad,
                            "init": "Nguyen-Widrow (hidden), uniform [-1, 1] (output)",
                            "validation_stop": False, "selection": "lowest validation mse_scaled"},
        "training": {"chosen_restart": best_k, **best.summary(), "seconds": seconds,
                     "chosen_restart_seconds": best.seconds, "restarts": summaries},
        "errors": errors,
        "baselines": baselines,
        "error_definitions": {
            "mse_scaled": "MSE with targets in the training split's mapminmax [-1, 1] scaling",
            "nmse": "mean over non-constant target columns of MSE / variance of the split's targets",
            "marker_rmse_mm": "RMS over samples of the Euclidean distance per marker, mm",
            "marker_rmse_mm_overall": "RMS over samples and markers of the Euclidean distance, mm",
            "rmse_per_parameter": "RMSE per free pose parameter, in its unit",
        },
        "input_names": list(ds.input_names), "input_units": "counts",
        "output_names": list(names), "output_units": units if kind == "pose" else "mm",
        "software": software_versions(),
    }
    return CalibrationResult(network=net, training=best, restarts=summaries, split=split, errors=errors,
                             card=card, seconds=seconds, kind=kind)


def _split_or_fail(ds: Dataset, config: CalibrationConfig):
    try:
        return make_split(config.split, len(ds), ds.configuration, ds.session, config.fractions, config.seed)
    except SplitError as exc:
        raise CalibrationError(str(exc)) from None


BASELINES = {
    "ridge": {"formula": "y = ((x - x_mean) / x_scale) @ W.T + b", "selection": "alpha with the lowest validation MSE"},
    "neighbours": {"formula": "y = sum_k w_k y_k / sum_k w_k over the k nearest training samples in standardised "
                              "input space, w_k = 1 / (distance_k + 1e-6)",
                   "selection": "k with the lowest validation MSE"},
}
"""The baselines a network is measured against, on the same labels and the same split."""


def _fit_baseline(kind: str, ds: Dataset, targets: np.ndarray, split: dict):
    if kind == "ridge":
        model = fit_ridge(ds.inputs, targets, split["train"], split["validation"])
        return model, {"alpha": model.alpha, "alphas": list(ALPHAS)}
    if kind == "neighbours":
        model = fit_neighbours(ds.inputs, targets, split["train"], split["validation"])
        return model, {"k": model.k, "ks": list(KS)}
    raise CalibrationError(f"unknown baseline {kind!r}; one of {', '.join(BASELINES)}")


def _baseline_errors(ds: Dataset, targets: np.ndarray, split: dict, names) -> dict:
    """Each baseline fitted on the network's training part (choice on its validation part) and scored on its
    test part, split by contact when the dataset flags it: what the network's figures mean beside."""
    out = {}
    te = split["test"]
    for kind in BASELINES:
        model, chosen = _fit_baseline(kind, ds, targets, split)
        scores = {"chosen": chosen, "test": evaluate(model.predict, ds.inputs[te], targets[te], names=names)}
        if ds.contact is not None and len(te):
            for label, mask in (("test_contact", ds.contact[te]), ("test_free", ~ds.contact[te])):
                if mask.any():
                    scores[label] = evaluate(model.predict, ds.inputs[te[mask]], targets[te[mask]], names=names)
        out[kind] = scores
    return out


def calibrate_baseline(ds: Dataset, kind: str, config: CalibrationConfig = CalibrationConfig(), *,
                       dataset_path: str | Path | None = None):
    """A baseline (`ridge`: `softtwin.model.ridge`, `neighbours`: `softtwin.model.neighbours`) on the same
    labels and split as the network; (model, card)."""
    t_start = time.perf_counter()
    targets, names, _kind = _targets(ds, False)
    method, split, split_info = _split_or_fail(ds, config)
    model, chosen = _fit_baseline(kind, ds, targets, split)
    errors = {label: evaluate(model.predict, ds.inputs[idx], targets[idx], names=names)
              for label, idx in split.items()}
    card = {
        "format": CARD_FORMAT, "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "kind": "markers", "network": {"architecture": kind, "n_inputs": ds.inputs.shape[1],
                                       "n_outputs": len(names), **chosen, **BASELINES[kind]},
        "dataset": {"path": str(Path(dataset_path).resolve()) if dataset_path else None, "sha256": ds.sha256(),
                    "samples": len(ds), "meta": ds.meta},
        "split": {"method": method, "description": DESCRIPTIONS[method], "seed": config.seed,
                  "fractions": list(config.fractions), "groups": split_info,
                  "sizes": {k: int(len(v)) for k, v in split.items()}},
        "labels": ds.meta.get("labels", "virtual truth" if "sim.dataset" in str(ds.meta.get("generator")) else None),
        "provenance": {k: ds.meta[k] for k in ("sources", "camera_model_sha256", "labels", "pairing") if k in ds.meta},
        "training": {"seconds": time.perf_counter() - t_start},
        "errors": errors, "input_names": list(ds.input_names), "input_units": "counts",
        "output_names": list(names), "output_units": "mm", "software": software_versions(),
    }
    return model, card


def write_baseline(model, card: dict, path: str | Path) -> tuple[Path, Path]:
    """The baseline as ONNX (it runs in the ffnn stage like a network) and its card beside it."""
    path = Path(path)
    export = export_neighbours_onnx if isinstance(model, NeighboursModel) else export_ridge_onnx
    sha = export(model, path, input_names=card["input_names"], output_names=card["output_names"],
                 metadata={"dataset_sha256": card["dataset"]["sha256"], "card": card_path_for(path).name,
                           "labels": str(card.get("labels"))})
    card = {**card, "model": {"file": path.name, "sha256": sha, "format": "onnx", "opset": 17, "dtype": "float64",
                              "input_tensor": "sensors", "output_tensor": "markers"}}
    cp = card_path_for(path)
    write_json(cp, card)
    return path, cp


def write_model(result: CalibrationResult, path: str | Path, *, dtype: str = "float64") -> tuple[Path, Path]:
    """Write the ONNX model and its card; returns (model path, card path)."""
    # lazy: pulls in onnx
    from softtwin.model.onnx_export import export_onnx

    path = Path(path)
    card = dict(result.card)
    output_name = "markers" if result.kind == "markers" else "pose"
    sha = export_onnx(result.network, path, dtype=dtype, output_name=output_name, metadata={
        "softtwin.kind": result.kind, "dataset_sha256": card["dataset"]["sha256"],
        "card": card_path_for(path).name, "labels": str(card.get("labels")), **model_outputs_of(result).metadata()})
    card["model"] = {"file": path.name, "sha256": sha, "format": "onnx", "opset": 17, "dtype": dtype,
                     "input_tensor": "sensors", "output_tensor": output_name}
    result.card = card
    cp = card_path_for(path)
    write_json(cp, card)
    return path, cp


def model_outputs_of(result: CalibrationResult):
    """What a trained model outputs: markers in base-frame mm, or (end-to-end) the dataset's pose parameters,
    in the convention its metadata names (the virtual actuator's: the bend of each bellow)."""
    # lazy: pulls in onnxruntime
    from softtwin.model.outputs import ModelOutputs

    if result.kind == "markers":
        return ModelOutputs()
    meta = result.card.get("dataset", {}).get("meta") or {}
    return ModelOutputs(kind="pose", units="rad", pose_convention=str(meta.get("pose_convention", "bellow_bend_rad")))


def write_json(path: Path, data: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, default=json_default) + "\n")
    tmp.replace(path)


def json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def load_card(path: str | Path) -> dict:
    """The card beside a model (pass the model or the card path)."""
    p = Path(path)
    if not p.name.endswith(".card.json"):
        p = card_path_for(p)
    return json.loads(p.read_text())


def software_versions() -> dict[str, str]:
    out = {"python": platform.python_version(), "platform": platform.platform()}
    for dist in ("softtwin", "numpy", "scipy", "onnx", "onnxruntime"):
        try:
            out[dist] = version(dist)
        except PackageNotFoundError:
            out[dist] = "not installed"
    return out
