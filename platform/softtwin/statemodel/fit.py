"""Recordings -> trained, exported, verified and reported state model (what `softtwin train-lstm` runs).

Held-out errors are computed on the exported ONNX models run by ONNX Runtime step by step, each
piece of the test block from a zero state: the figures are those of the artefact the live stage
loads, not of the PyTorch objects.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from softtwin.statemodel.dataset import INPUT_CHANNELS, INPUT_UNITS, MAX_LOST_SAMPLES, Series, load_series, usual_step
from softtwin.statemodel.export import export_ffnn, export_lstm, verify_lstm
from softtwin.statemodel.metrics import block_errors
from softtwin.statemodel.report import write_report
from softtwin.statemodel.runtime import StateModelRuntime
from softtwin.statemodel.split import Block, Split, SplitConfig, split_by_time
from softtwin.statemodel.train import TrainConfig, TrainError, import_torch, train_models

CARD_FORMAT = "softtwin.state-model-card/1"
VERIFY_TOLERANCE_PER_MM = 1e-5


def output_paths(model_path: Path) -> dict[str, Path]:
    """The files written next to `state.onnx`."""
    stem = model_path.with_suffix("") if model_path.suffix == ".onnx" else model_path
    return {"lstm": model_path, "ffnn": stem.with_name(stem.name + ".ffnn.onnx"),
            "card": stem.with_name(stem.name + ".card.json"), "report": stem.with_name(stem.name + ".report.md"),
            "stem": stem}


def _run(model_bytes: bytes, block: Block) -> list[np.ndarray]:
    rt = StateModelRuntime(model_bytes)
    return [rt.run_sequence(p.inputs) for p in block.pieces]


def _block_info(block: Block, t0_ns: int) -> dict:
    if not block.pieces:
        return {"samples": 0, "targets": 0, "start_s": 0.0, "end_s": 0.0}
    return {"samples": block.n_samples, "targets": block.n_targets,
            "start_s": (int(block.pieces[0].t_ns[0]) - t0_ns) / 1e9,
            "end_s": (int(block.pieces[-1].t_ns[-1]) - t0_ns) / 1e9}


def _card(paths, series: list[Series], split: Split, split_config: SplitConfig, result, usual: int,
          period_s: float, held_out: dict, max_diff: float) -> dict:
    t0 = min(int(s.t_ns[0]) for s in series if len(s))
    skipped: dict[str, int] = {}
    for s in series:
        for k, v in s.skipped.items():
            skipped[k] = skipped.get(k, 0) + v
    hidden = result.config.hidden
    return {
        "format": CARD_FORMAT,
        "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "model": paths["lstm"].name, "baseline": paths["ffnn"].name,
        "inputs": [{"name": n, "unit": u, "from": "sensors/raw channel"} for n, u in zip(INPUT_CHANNELS, INPUT_UNITS)],
        "onnx": {"opset": 17, "inputs": {"x": [1, 2], "h": [1, hidden], "c": [1, hidden]},
                 "outputs": {"curvature": [1, 1], "h_out": [1, hidden], "c_out": [1, hidden]},
                 "state": (f"zero, then {result.config.warmup} steps on the first sample, at start and when the "
                           f"sample counter goes back or more than {MAX_LOST_SAMPLES} samples are lost "
                           f"(usual counter step {usual})")},
        "output": {"name": "curvature_per_mm", "unit": "1/mm", "stream": "radius",
                   "radius": "1 / curvature; |curvature| < 1e-4 1/mm is STRAIGHT"},
        "normalisation": {**result.normaliser.as_dict(), "folded_into_graph": True,
                          "note": "the graph takes raw bar and V and gives 1/mm"},
        "data": {"recordings": [s.name for s in series], "frames": int(sum(len(s) for s in series)),
                 "with_target": int(sum(np.isfinite(s.curvature_per_mm).sum() for s in series)),
                 "with_truth": int(sum(np.isfinite(s.truth_per_mm).sum() for s in series)),
                 "skipped": skipped, "usual_index_step": usual, "sample_period_s": period_s,
                 "split": {b.name: _block_info(b, t0) for b in split.blocks()}, **asdict(split_config)},
        "training": result.history,
        "held_out": held_out,
        "lstm_beats_ffnn": bool(held_out["lstm"]["camera"]["rmse_per_mm"] < held_out["ffnn"]["camera"]["rmse_per_mm"]),
        "verification": {"onnxruntime_vs_torch_max_abs_per_mm": max_diff, "tolerance_per_mm": VERIFY_TOLERANCE_PER_MM,
                         "how": "test block, ONNX Runtime one step at a time vs PyTorch over the whole sequence"},
    }


def fit(recordings: list[Path], model_path: Path, config: TrainConfig = TrainConfig(),
        split_config: SplitConfig = SplitConfig(), robot: str | None = None, progress: bool = False,
        log=lambda msg: None) -> dict:
    """Train both models on the recordings, write the ONNX files, the card and the report; the card."""
    torch = import_torch()  # before reading anything: say early that it is missing
    series = []
    for path in recordings:
        s = load_series(Path(path), robot)
        log(f"{path}: {len(s)} frames, {int(np.isfinite(s.curvature_per_mm).sum())} with a valid radius")
        series.append(s)
    steps = np.concatenate([np.diff(s.sample_index) for s in series if len(s) > 1] or [np.ones(1, dtype=np.int64)])
    usual = usual_step(np.concatenate([[0], np.cumsum(steps[steps > 0])]))
    dts = np.concatenate([np.diff(s.t_ns) for s in series if len(s) > 1] or [[0]])
    period_s = float(np.median(dts) / 1e9)
    split = split_by_time(series, split_config)
    log(f"split by time: train {split.train.n_targets}, validation {split.validation.n_targets}, "
        f"test {split.test.n_targets} samples with a target")
    result = train_models(split, config, progress=progress)
    meta = {"usual_index_step": usual, "sample_period_s": period_s, "warmup_steps": config.warmup,
            "trained_on": [s.name for s in series]}
    lstm_bytes = export_lstm(torch, result.lstm, result.normaliser, meta)
    ffnn_bytes = export_ffnn(torch, result.ffnn, result.normaliser, meta)
    max_diff = verify_lstm(torch, result.lstm, result.normaliser, lstm_bytes, split.test, config.warmup)
    if not max_diff <= VERIFY_TOLERANCE_PER_MM:
        raise TrainError(f"the exported ONNX model differs from the PyTorch model by {max_diff:.3g} 1/mm "
                         f"(tolerance {VERIFY_TOLERANCE_PER_MM:g}); not written")
    lstm_pred, ffnn_pred = _run(lstm_bytes, split.test), _run(ffnn_bytes, split.test)
    held_out = {"lstm": block_errors(lstm_pred, split.test), "ffnn": block_errors(ffnn_pred, split.test)}
    paths = output_paths(Path(model_path))
    paths["lstm"].parent.mkdir(parents=True, exist_ok=True)
    card = _card(paths, series, split, split_config, result, usual, period_s, held_out, max_diff)
    card["report"] = write_report(paths["stem"], card, split, lstm_pred, ffnn_pred).name
    paths["lstm"].write_bytes(lstm_bytes)
    paths["ffnn"].write_bytes(ffnn_bytes)
    paths["card"].write_text(json.dumps(card, indent=2))
    return card
