"""Errors of a curvature prediction over a block (pure numpy).

Curvature errors (1/mm) against the camera's measurement on every sample with a valid target, and
against the emulated plant's truth where the recording has it. Radius errors (mm) only where the
camera fitted a finite radius (status OK) and the prediction is a finite radius of the same sign:
radius is 1/curvature, so near straight a tiny curvature error is a huge radius error; the median
and the relative error are what say something there.
"""

from __future__ import annotations

import numpy as np

from softtwin.statemodel.dataset import STATUS_OK
from softtwin.statemodel.split import Block


def curvature_errors(pred: np.ndarray, target: np.ndarray) -> dict:
    ok = np.isfinite(target) & np.isfinite(pred)
    e = pred[ok] - target[ok]
    if not len(e):
        return {"n": 0}
    a = np.abs(e)
    return {"n": int(len(e)), "rmse_per_mm": float(np.sqrt(np.mean(e * e))), "mae_per_mm": float(a.mean()),
            "p95_abs_per_mm": float(np.percentile(a, 95)), "max_abs_per_mm": float(a.max()),
            "bias_per_mm": float(e.mean())}


def radius_errors(pred: np.ndarray, target: np.ndarray, status: np.ndarray) -> dict:
    ok = (status == STATUS_OK) & np.isfinite(target) & np.isfinite(pred) & (target != 0) \
        & (np.sign(pred) == np.sign(target))
    if not ok.any():
        return {"n": 0}
    r_true, r_pred = 1.0 / target[ok], 1.0 / pred[ok]
    a = np.abs(r_pred - r_true)
    rel = a / np.abs(r_true)
    return {"n": int(ok.sum()), "median_abs_mm": float(np.median(a)), "p90_abs_mm": float(np.percentile(a, 90)),
            "median_relative": float(np.median(rel)), "p90_relative": float(np.percentile(rel, 90))}


def block_errors(pred: list[np.ndarray], block: Block) -> dict:
    """All errors of one model over one block (predictions per piece, as the block's pieces)."""
    p = np.concatenate(pred) if pred else np.zeros(0)
    out = {"camera": curvature_errors(p, block.cat("target")),
           "radius": radius_errors(p, block.cat("target"), block.cat("status"))}
    truth = block.cat("truth")
    if np.isfinite(truth).any():
        out["truth"] = curvature_errors(p, truth)
    return out
