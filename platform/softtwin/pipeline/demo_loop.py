"""The real calibration loop of `softtwin demo`, on the virtual rig: what a lab does with the real one.

1. a calibration session (`softtwin session --profile bellows-finger`: set points, camera,
   footage in mm) over obstacle angles ``calibration_angles``;
2. labels from its footage (`softtwin dataset --from`), and, for comparison only, the same
   frames labelled with the virtual truth (``--labels truth``);
3. three models on the same frames and the same block split: the network on the footage labels
   (the lab's model), the network on the virtual truth (what perfect labels would give), and the
   ridge baseline on the footage labels (what a linear map gives);
4. an evaluation session with obstacle angles none of the calibration had (``evaluation_angles``);
5. each model rerun over it (`softtwin reprocess`, ffnn and shape) and compared (`softtwin
   compare`) against its footage and against the virtual truth.

Every step writes the file the matching command would, in ``folder``, so each can be rerun or
inspected by hand.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from softtwin.profiles import RobotProfile

MODELS = (("footage", "network, footage labels"), ("truth", "network, virtual-truth labels"),
          ("ridge", "ridge, footage labels"))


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
            raise ValueError("the loop needs at least 10 calibration configurations and 1 evaluation configuration")
        cal = {a for lo, hi in self.calibration_angles for a in range(lo, hi + 1)}
        if any(a in cal for lo, hi in self.evaluation_angles for a in range(lo, hi + 1)):
            raise ValueError("the evaluation angles must be ones the calibration never used")


def _session(zsession, profile, robot: str, output: Path, count: int, angles, seed: int, registry, metadata,
             stop) -> dict:
    from softtwin.pipeline.calibration_session import CalibrationSession, CalibrationSessionConfig
    from softtwin.station.configurations import PlanConfig

    config = CalibrationSessionConfig(output=output, plan=PlanConfig(count=count, angle_bands=angles, seed=seed),
                                      seed=seed)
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
    import threading

    from softtwin.bus.session import open_session
    from softtwin.footage.dataset import dataset_from_recordings
    from softtwin.model.calibrate import CalibrationConfig, calibrate, calibrate_ridge, write_model, write_ridge
    from softtwin.model.dataset import save_dataset
    from softtwin.msgs import SchemaRegistry
    from softtwin.pipeline.reprocess import reprocess

    stop = stop or threading.Event()
    folder = Path(loop.folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = {name: folder / f"{name}.mcap" for name in ("calibration", "evaluation")}
    for p in paths.values():
        if p.exists():
            raise ValueError(f"{p} already exists; remove {folder} or choose another -o name")
    registry = SchemaRegistry.default()
    out: dict = {"folder": str(folder), "steps_s": {}}
    t = time.monotonic()
    zsession = open_session(bus)
    try:
        say(f"demo 1/5: calibration session, {loop.calibration_configurations} configurations, obstacle angles "
            f"{_bands(loop.calibration_angles)} -> {paths['calibration']}")
        out["calibration_session"] = _session(zsession, profile, robot, paths["calibration"],
                                              loop.calibration_configurations, loop.calibration_angles, loop.seed,
                                              registry, metadata, stop)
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
        say(f"demo 3/5: training the network on footage labels, on virtual-truth labels, and the ridge baseline "
            f"({loop.restarts} restarts x {loop.epochs} epochs) ...")
        cfg = CalibrationConfig(seed=loop.seed, epochs=loop.epochs, restarts=loop.restarts)
        models, cards = {}, {}
        for labels in ("footage", "truth"):
            result = calibrate(datasets[labels], cfg, dataset_path=folder / f"calibration-{labels}.npz")
            models[labels], _card_path = write_model(result, folder / f"model-{labels}.onnx")
            cards[labels] = result.card
        ridge, ridge_card = calibrate_ridge(datasets["footage"], cfg, dataset_path=folder / "calibration-footage.npz")
        models["ridge"], _ = write_ridge(ridge, ridge_card, folder / "model-ridge.onnx")
        cards["ridge"] = ridge_card
        out["models"] = {name: {"file": str(models[name]), "split": cards[name]["split"]["method"],
                                "test_marker_rmse_mm": cards[name]["errors"]["test"].get("marker_rmse_mm_overall")}
                         for name in models}
        out["steps_s"]["training"] = time.monotonic() - t
        t = time.monotonic()
        say(f"demo 4/5: evaluation session, {loop.evaluation_configurations} configurations, obstacle angles "
            f"{_bands(loop.evaluation_angles)} (none seen in calibration) -> {paths['evaluation']}")
        out["evaluation_session"] = _session(zsession, profile, robot, paths["evaluation"],
                                             loop.evaluation_configurations, loop.evaluation_angles, loop.seed + 1,
                                             registry, metadata, stop)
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


def _bands(bands) -> str:
    return ",".join(f"{lo}-{hi}" for lo, hi in bands)


def format_loop(s: dict) -> list[str]:
    lab = s["labels"]["footage"]
    lines = [f"calibration loop ({s['folder']}):",
             f"  calibration: {s['calibration_session']['configurations']['done']} configurations, "
             f"{s['calibration_session']['samples']} sensor frames; footage labels kept {lab['kept']}, dropped "
             f"missing {lab['missing']}, occluded {lab['occluded']}, mis-ordered {lab['mis_ordered']}, "
             f"too fast {lab['too_fast']}, sensor outliers {lab['sensor_outlier']}",
             f"  evaluation: {s['evaluation_session']['configurations']['done']} configurations with obstacle "
             f"angles the calibration never used",
             f"  {'model':<32} {'vs footage':>11} {'vs virtual truth':>17} {'tip vs truth':>13}   (marker RMSE, mm)"]

    def f(v) -> str:
        return "-" if v is None else f"{v:.3f}"

    for name, label in MODELS:
        e = s["evaluation"][name]
        lines.append(f"  {label:<32} {f(e['vs_footage'].get('marker_rmse_mm')):>11} "
                     f"{f(e['vs_truth'].get('marker_rmse_mm')):>17} {f(e['vs_truth'].get('tip_rmse_mm')):>13}")
    steps = ", ".join(f"{k.replace('_', ' ')} {v:.0f} s" for k, v in s["steps_s"].items())
    lines.append(f"  time: {steps}")
    return lines
