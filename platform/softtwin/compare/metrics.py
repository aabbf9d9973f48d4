"""Errors of a reconstruction against ground truth, in mm (pure functions).

- per-marker error: the distance between a predicted marker and the truth marker of the
  same id at the same instant;
- tip error: the same for the last marker (the tip is what an operator steers);
- curve distance: how far the truth curve (the arc-length spline through the truth markers,
  sampled densely) lies from the reconstructed spline (a polyline of its samples), as the
  mean and the maximum over the truth curve; it sees a wrong shape between the markers that
  marker errors alone miss.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from softtwin.shape.spline import SplineError, fit_spline

CURVE_SAMPLES = 64


def marker_errors(pred_mm: np.ndarray, truth_mm: np.ndarray) -> np.ndarray:
    """(N, K, 3) and (N, K, 3) -> (N, K) distances; NaN where either side is missing."""
    return np.linalg.norm(np.asarray(pred_mm, dtype=np.float64) - np.asarray(truth_mm, dtype=np.float64), axis=-1)


def point_polyline_distance(points: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    """Distance of each point (M, 3) to the nearest point of the polyline (P, 3)."""
    p = np.asarray(points, dtype=np.float64)
    a = np.asarray(polyline, dtype=np.float64)
    if len(a) == 1:
        return np.linalg.norm(p - a[0], axis=1)
    s0, s1 = a[:-1], a[1:]
    d = s1 - s0
    dd = np.maximum((d * d).sum(axis=1), 1e-18)
    rel = p[:, None, :] - s0[None, :, :]
    u = np.clip((rel * d[None]).sum(axis=2) / dd[None], 0.0, 1.0)
    nearest = s0[None] + u[..., None] * d[None]
    return np.sqrt(((p[:, None, :] - nearest) ** 2).sum(axis=2)).min(axis=1)


def truth_curve(truth_markers_mm: np.ndarray, samples: int = CURVE_SAMPLES) -> np.ndarray | None:
    """The arc-length spline through the (finite) truth markers, sampled; None if it cannot be fitted."""
    m = np.asarray(truth_markers_mm, dtype=np.float64)
    m = m[np.isfinite(m).all(axis=1)]
    if len(m) < 2:
        return None
    try:
        spline = fit_spline(m)
        pts, _ = spline.evaluate(np.linspace(0.0, spline.length_mm, samples))
    except (SplineError, ValueError):
        return None
    if pts.shape[1] == 2:
        pts = np.column_stack([pts, np.zeros(len(pts))])
    return pts


def curve_distance(pred_curve_mm: np.ndarray | None, truth_markers_mm: np.ndarray) -> tuple[float, float]:
    """(mean, max) distance of the truth curve from the reconstructed curve; NaN if either is missing."""
    if pred_curve_mm is None or len(pred_curve_mm) == 0 or not np.isfinite(pred_curve_mm).all():
        return float("nan"), float("nan")
    truth = truth_curve(truth_markers_mm)
    if truth is None:
        return float("nan"), float("nan")
    d = point_polyline_distance(truth, pred_curve_mm)
    return float(d.mean()), float(d.max())


@dataclass(frozen=True)
class ErrorStats:
    n: int
    mean: float
    rmse: float
    median: float
    p95: float
    max: float

    def as_dict(self) -> dict:
        return self.__dict__.copy()


def error_stats(values) -> ErrorStats:
    v = np.asarray(values, dtype=np.float64).ravel()
    v = v[np.isfinite(v)]
    if len(v) == 0:
        nan = float("nan")
        return ErrorStats(0, nan, nan, nan, nan, nan)
    return ErrorStats(n=int(len(v)), mean=float(v.mean()), rmse=float(np.sqrt(np.mean(v * v))),
                      median=float(np.median(v)), p95=float(np.percentile(v, 95)), max=float(v.max()))


@dataclass
class Comparison:
    """Paired errors over time of one reconstruction against one truth."""

    label: str
    t_ns: np.ndarray
    marker_ids: np.ndarray
    marker_error_mm: np.ndarray
    """(N, K)"""
    tip_error_mm: np.ndarray
    curve_mean_mm: np.ndarray
    curve_max_mm: np.ndarray
    pred_mm: np.ndarray
    """(N, K, 3) the paired reconstruction, for plots"""
    truth_mm: np.ndarray

    def summary(self) -> dict:
        per_marker = {int(i): error_stats(self.marker_error_mm[:, k]).as_dict()
                      for k, i in enumerate(self.marker_ids)}
        return {"label": self.label, "pairs": int(len(self.t_ns)),
                "markers": error_stats(self.marker_error_mm).as_dict(), "per_marker": per_marker,
                "tip": error_stats(self.tip_error_mm).as_dict(),
                "curve_mean": error_stats(self.curve_mean_mm).as_dict(),
                "curve_max": error_stats(self.curve_max_mm).as_dict()}


def compare_markers(label: str, t_ns: np.ndarray, ids: np.ndarray, pred_mm: np.ndarray, truth_mm: np.ndarray,
                    pred_curves: list[np.ndarray | None] | None = None) -> Comparison:
    """Errors of predictions already paired with the truth (same rows, same id columns).

    Without `pred_curves` (no spline recorded) the reconstructed curve is the spline through
    the predicted markers, as the shape stage would fit it."""
    err = marker_errors(pred_mm, truth_mm)
    tip = err[:, -1] if err.shape[1] else np.full(len(t_ns), np.nan)
    c_mean = np.full(len(t_ns), np.nan)
    c_max = np.full(len(t_ns), np.nan)
    for n in range(len(t_ns)):
        curve = pred_curves[n] if pred_curves is not None else truth_curve(pred_mm[n])
        c_mean[n], c_max[n] = curve_distance(curve, truth_mm[n])
    return Comparison(label, np.asarray(t_ns, dtype=np.int64), np.asarray(ids), err, tip, c_mean, c_max,
                      np.asarray(pred_mm, dtype=np.float64), np.asarray(truth_mm, dtype=np.float64))
