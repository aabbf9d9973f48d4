"""The real calibration loop of `softtwin demo`, on the virtual rig: what a lab does with the real one.

0. the camera calibrated the way a lab does it (`softtwin camera calibrate` on checkerboard views,
   `softtwin camera model` on a board in the bending plane: `camera.lab`), through lens blur, noise
   and JPEG; the footage stage of both sessions converts pixels to mm with that model, not with
   the virtual camera's exact one, and the sessions' frames are rendered with the same blur;
1. a calibration session (`softtwin session --profile bellows-finger`: set points, camera,
   footage in mm) over obstacle angles ``calibration_angles``;
2. labels from its footage (`softtwin dataset --from`), and, for comparison only, the same
   frames labelled with the virtual truth (``--labels truth``);
3. four models on the same frames and the same block split: the network on the footage labels
   (the lab's model), the network on the virtual truth (what perfect labels would give), and two
   baselines on the footage labels: ridge (what a linear map gives) and k nearest neighbours
   (what look-up in the calibration set gives);
4. an evaluation session with obstacle angles none of the calibration had (``evaluation_angles``);
5. each model rerun over it (`softtwin reprocess`, ffnn and shape) and compared (`softtwin
   compare`) against its footage and against the virtual truth.

Every step writes the file the matching command would, in ``folder``, so each can be rerun or
inspected by hand.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from softtwin.bus.session import open_session
from softtwin.errors import ConfigError
from softtwin.model.dataset import save_dataset
from softtwin.msgs import SchemaRegistry
from softtwin.pipeline.calibration_session import CalibrationSession, CalibrationSessionConfig
from softtwin.pipeline.reprocess import reprocess
from softtwin.profiles import RobotProfile
from softtwin.sim.dataset import make_calibration_dataset
from softtwin.station.configurations import PlanConfig

MODELS = (("footage", "network, footage labels"), ("truth", "network, virtual-truth labels"),
          ("ridge", "ridge, footage labels"), ("neighbours", "nearest neighbours, footage labels"))


@dataclass(frozen=True)
class LoopConfig:
    folder: Path
    calibration_configurations: int = 100
    evaluation_configurations: int = 30
    calibration_angles: tuple[tuple[int, int], ...] = ((0, 35), (50, 70), (85, 120))
    evaluation_angles: tuple[tuple[int, int], ...] = ((36, 49), (71, 84))
    epochs: int = 400
    restarts: int = 2
    seed: int = 0

    def __post_init__(self) -> None:
        if self.calibration_configurations < 10 or self.evaluation_configurations < 1:
            raise ConfigError("the loop needs at least 10 calibration configurations and 1 evaluation configuration")
        cal = {a for lo, hi in self.calibration_angles for a in range(lo, hi + 1)}
        if any(a in cal for lo, hi in self.evaluation_angles for a in range(lo, hi + 1)):
            raise ConfigError("the evaluation angles must be ones the calibration never used")


def _session(zsession, profile, robot: str, output: Path, count: int, angles, seed: int, registry, metadata,
             stop, camera_model_json: str, blur_px: float) -> dict:

    config = CalibrationSessionConfig(output=output, plan=PlanConfig(count=count, angle_bands=angles, seed=seed),
                                      seed=seed, camera_model_json=camera_model_json, render_blur_px=blur_px)
    cal = CalibrationSession(zsession, profile, robot, config, registry, metadata)
    try:
        summary = cal.run(stop.is_set)
    finally:
        result = cal.close()
    summary["files"] = [str(f) for f in result.get("files", [])]
    return summary


def run_loop(profile: RobotProfile, robot: str, loop: LoopConfig, bus, metadata: dict[str, str], *,
             score: Callable[[Path, str], dict], say=print, stop=None) -> dict:
    """The loop; `score(recording, truth)` compares a reprocessed recording with "footage" or "sim" truth
    (`softtwin.compare.run.score_recording`, passed in: compare sits above the pipeline)."""
    # lazy: pulls in cv2
    from softtwin.camera.lab import LabConfig, lab_model

    # lazy: pulls in cv2
    from softtwin.footage.dataset import dataset_from_recordings

    # lazy: pulls in scipy
    from softtwin.model.calibrate import CalibrationConfig, calibrate, calibrate_baseline, write_baseline, write_model

    stop = stop or threading.Event()
    folder = Path(loop.folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = {name: folder / f"{name}.mcap" for name in ("calibration", "evaluation")}
    for p in paths.values():
        if p.exists():
            raise ConfigError(f"{p} already exists; remove {folder} or choose another -o name")
    registry = SchemaRegistry.default()
    out: dict = {"folder": str(folder), "steps_s": {}}
    t = time.monotonic()
    lab = LabConfig(seed=loop.seed)
    say(f"demo 0/5: the camera calibrated as a lab does it: {lab.views} views of a checkerboard, one board in the "
        f"bending plane, blur {lab.blur_sigma_px:g} px, noise, JPEG {lab.jpeg_quality} -> {folder / 'camera'}")
    camera_model, camera_cal = lab_model(folder / "camera", lab)
    camera_model.save(folder / "camera-model.json")
    out["camera"] = {"model": str(folder / "camera-model.json"), "calibration_rms_px": camera_cal.calibration.rms_px,
                     "marker_error_mm": _camera_error(profile, camera_model)}
    out["steps_s"]["camera"] = time.monotonic() - t
    t = time.monotonic()
    sessions = {"camera_model_json": camera_model.to_json(), "blur_px": lab.blur_sigma_px}
    zsession = open_session(bus)
    try:
        say(f"demo 1/5: calibration session, {loop.calibration_configurations} configurations, obstacle angles "
            f"{_bands(loop.calibration_angles)} -> {paths['calibration']}")
        out["calibration_session"] = _session(zsession, profile, robot, paths["calibration"],
                                              loop.calibration_configurations, loop.calibration_angles, loop.seed,
                                              registry, metadata, stop, **sessions)
        out["steps_s"]["calibration_session"] = time.monotonic() - t
        if stop.is_set():
            raise KeyboardInterrupt
        t = time.monotonic()
        say("demo 2/5: labels from the footage (and, to compare, from the virtual truth)")
        datasets, reports = {}, {}
        for labels in ("footage", "truth"):
            ds, rep = dataset_from_recordings([paths["calibration"]], profile, labels=labels)
            save_dataset(folder / f"calibration-{labels}.npz", ds)
            datasets[labels], reports[labels] = ds, rep["totals"]
        out["labels"] = reports
        say(f"  footage labels: kept {reports['footage']['kept']} of {reports['footage']['sensor_frames']} frames "
            f"(missing {reports['footage']['missing']}, occluded {reports['footage']['occluded']}, mis-ordered "
            f"{reports['footage']['mis_ordered']}, too fast {reports['footage']['too_fast']}, sensor outliers "
            f"{reports['footage']['sensor_outlier']})")
        out["steps_s"]["labels"] = time.monotonic() - t
        t = time.monotonic()
        say(f"demo 3/5: training the network on footage labels, on virtual-truth labels, and the ridge and "
            f"nearest-neighbour baselines ({loop.restarts} restarts x {loop.epochs} epochs) ...")
        cfg = CalibrationConfig(seed=loop.seed, epochs=loop.epochs, restarts=loop.restarts)
        models, cards = {}, {}
        for labels in ("footage", "truth"):
            result = calibrate(datasets[labels], cfg, dataset_path=folder / f"calibration-{labels}.npz")
            models[labels], _card_path = write_model(result, folder / f"model-{labels}.onnx")
            cards[labels] = result.card
        for kind in ("ridge", "neighbours"):
            baseline, cards[kind] = calibrate_baseline(datasets["footage"], kind, cfg,
                                                       dataset_path=folder / "calibration-footage.npz")
            models[kind], _ = write_baseline(baseline, cards[kind], folder / f"model-{kind}.onnx")
        out["models"] = {name: {"file": str(models[name]), "split": cards[name]["split"]["method"],
                                "test_marker_rmse_mm": cards[name]["errors"]["test"].get("marker_rmse_mm_overall")}
                         for name in models}
        out["steps_s"]["training"] = time.monotonic() - t
        t = time.monotonic()
        say(f"demo 4/5: evaluation session, {loop.evaluation_configurations} configurations, obstacle angles "
            f"{_bands(loop.evaluation_angles)} (none seen in calibration) -> {paths['evaluation']}")
        out["evaluation_session"] = _session(zsession, profile, robot, paths["evaluation"],
                                             loop.evaluation_configurations, loop.evaluation_angles, loop.seed + 1,
                                             registry, metadata, stop, **sessions)
        out["steps_s"]["evaluation_session"] = time.monotonic() - t
    finally:
        zsession.close()
    if stop.is_set():
        raise KeyboardInterrupt
    t = time.monotonic()
    say("demo 5/5: each model rerun over the evaluation session, compared with its footage and the virtual truth")
    out["evaluation"] = {}
    for name, label in MODELS:
        rec = folder / f"evaluation-{name}.mcap"
        rec.unlink(missing_ok=True)
        reprocess([paths["evaluation"]], models[name], rec, stages="ffnn,shape")
        out["evaluation"][name] = {"label": label, "recording": str(rec), "vs_footage": score(rec, "footage"),
                                   "vs_truth": score(rec, "sim")}
    out["steps_s"]["evaluation"] = time.monotonic() - t
    out["model"] = str(models["footage"])
    return out


def _camera_error(profile: RobotProfile, model) -> dict:
    """How far markers read through the lab's model land from where they are (exact pixels, 200 shapes)."""
    # lazy: loaded only when this runs
    import numpy as np

    # lazy: pulls in cv2
    from softtwin.camera.lab import footage_errors

    ds = make_calibration_dataset(profile, n=200, seed=1)
    err = footage_errors(model, ds.targets.reshape(len(ds), -1, profile.markers.dims)[:, 1:])
    return {"rms": float(np.sqrt((err ** 2).mean())), "max": float(err.max())}


def _bands(bands) -> str:
    return ",".join(f"{lo}-{hi}" for lo, hi in bands)


def format_loop(s: dict) -> list[str]:
    lab = s["labels"]["footage"]
    lines = [f"calibration loop ({s['folder']}):",
             f"  calibration: {s['calibration_session']['configurations']['done']} configurations, "
             f"{s['calibration_session']['samples']} sensor frames; footage labels kept {lab['kept']}, dropped "
             f"missing {lab['missing']}, occluded {lab['occluded']}, mis-ordered {lab['mis_ordered']}, "
             f"too fast {lab['too_fast']}, sensor outliers {lab['sensor_outlier']}",
             f"  camera: the lab's model (reprojection RMS {s['camera']['calibration_rms_px']:.3f} px) puts markers "
             f"{s['camera']['marker_error_mm']['rms']:.3f} mm RMS (max {s['camera']['marker_error_mm']['max']:.3f}) "
             f"from where the true camera's does",
             f"  evaluation: {s['evaluation_session']['configurations']['done']} configurations with obstacle "
             f"angles the calibration never used",
             "  marker RMSE against the footage and the virtual truth, tip marker RMSE, mean distance of the true "
             "markers from the spline, bone position RMSE (mm) and orientation RMSE (deg), all but the first "
             "against the virtual truth:",
             f"  {'model':<36} {'footage':>8} {'truth':>7} {'tip':>6} {'curve':>6} {'bones':>6} {'deg':>6}"]

    def f(v) -> str:
        return "-" if v is None else f"{v:.3f}"

    for name, label in MODELS:
        e, t = s["evaluation"][name], s["evaluation"][name]["vs_truth"]
        lines.append(f"  {label:<36} {f(e['vs_footage'].get('marker_rmse_mm')):>8} "
                     f"{f(t.get('marker_rmse_mm')):>7} {f(t.get('tip_rmse_mm')):>6} {f(t.get('curve_mean_mm')):>6} "
                     f"{f(t.get('bone_position_rmse_mm')):>6} {f(t.get('bone_orientation_rmse_deg')):>6}")
    for name, label in MODELS:
        bins = s["evaluation"][name]["vs_truth"].get("bins") or {}
        if bins:
            lines.append(f"  {label:<36} by difficulty vs truth: " + ", ".join(
                f"{b} {f(v['marker_rmse_mm'])} (n={v['n']})" for b, v in bins.items()))
    steps = ", ".join(f"{k.replace('_', ' ')} {v:.0f} s" for k, v in s["steps_s"].items())
    lines.append(f"  time: {steps}")
    return lines
