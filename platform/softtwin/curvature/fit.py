"""The circle fit of the skeleton points, and when an arc is straight (pure numpy + scipy).

Levenberg-Marquardt (MINPACK's lmder through `scipy.optimize.leastsq`, called exactly as
`least_squares(method="lm")` calls it, without that wrapper's per-call overhead) over the centre
(cx, cy) and radius R, residuals `|p_i - c| - R`: it minimises the spread of the point radii around R. As in
the original the centre starts at the points' mean and R at their mean distance from it (when
that start is too far from a nearly straight arc's distant centre for LM to converge, it starts
again from the algebraic (Kasa) circle through the points, which has no such trouble). A
refit (`refits`) drops the points whose residual is far outside the robust spread (3 x 1.4826 x MAD): the
short spurs Zhang-Suen thinning leaves at the square ends of the silhouette.

Straight: a finite circle through near-collinear points is a fit to noise, so the points are
first tested against a line (principal axis): if their spread across it, after the same robust
trim, is below `straight_sagitta_mm`, the arc is straight (infinite radius). A fitted circle
whose sagitta over the points' angular span is below that bound is straight too: its bending is
below what the camera resolves.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import leastsq

from softtwin.errors import ConfigError

OK, NO_FIT, STRAIGHT, DEGENERATE = 0, 1, 2, 3
"""The `softtwin_msgs/msg/Curvature` status codes."""
STATUS_NAMES = {OK: "ok", NO_FIT: "no fit", STRAIGHT: "straight", DEGENERATE: "degenerate"}


@dataclass(frozen=True)
class FitConfig:
    straight_sagitta_mm: float = 0.4
    """Bending below this (deviation of the points from their chord line, mm) is reported straight."""
    max_residual_mm: float = 1.0
    """RMS spread of the point radii above which the fit is refused (NO_FIT: not an arc)."""
    max_points: int = 300
    """Skeleton points used by the fit (evenly subsampled beyond this)."""
    min_points: int = 20
    trim_sigmas: float = 3.0
    min_trim_mm: float = 0.15
    """Points are only trimmed when their residual exceeds this as well (noise floor)."""
    refits: int = 1
    max_evaluations: int = 200

    def __post_init__(self) -> None:
        for name in ("straight_sagitta_mm", "max_residual_mm", "trim_sigmas", "min_trim_mm"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"{name} must be positive")
        if self.min_points < 5 or self.max_points < self.min_points:
            raise ConfigError("need 5 <= min_points <= max_points")
        if self.refits < 0 or self.max_evaluations < 10:
            raise ConfigError("refits must be >= 0 and max_evaluations >= 10")


@dataclass(frozen=True)
class CircleFit:
    status: int
    radius_mm: float = 0.0
    """Valid when status is OK, else 0."""
    centre_mm: tuple[float, float] | None = None
    residual_mm: float = 0.0
    point_count: int = 0
    reason: str = ""

    @property
    def status_name(self) -> str:
        return STATUS_NAMES[self.status]


def _robust_keep(residuals: np.ndarray, cfg: FitConfig) -> np.ndarray:
    med = np.median(residuals)
    mad = 1.4826 * np.median(np.abs(residuals - med))
    return np.abs(residuals - med) <= max(cfg.trim_sigmas * mad, cfg.min_trim_mm)


def line_spread_mm(points: np.ndarray, cfg: FitConfig) -> float:
    """Peak-to-peak distance of the points across their principal axis, after a robust trim."""
    q = points - points.mean(axis=0)
    _, _, vt = np.linalg.svd(q, full_matrices=False)
    across = q @ vt[1]
    keep = _robust_keep(across, cfg)
    kept = across[keep] if keep.sum() >= cfg.min_points else across
    return float(kept.max() - kept.min())


def _residuals(x: np.ndarray, p: np.ndarray) -> np.ndarray:
    return np.hypot(p[:, 0] - x[0], p[:, 1] - x[1]) - x[2]


def _jacobian(x: np.ndarray, p: np.ndarray) -> np.ndarray:
    dx, dy = p[:, 0] - x[0], p[:, 1] - x[1]
    d = np.maximum(np.hypot(dx, dy), 1e-12)
    return np.column_stack([-dx / d, -dy / d, -np.ones(len(p))])


def angular_span_rad(points: np.ndarray, centre: np.ndarray) -> float:
    """Angle the points cover around `centre` (2 pi minus the largest empty gap)."""
    a = np.sort(np.arctan2(points[:, 1] - centre[1], points[:, 0] - centre[0]))
    gaps = np.diff(np.concatenate([a, a[:1] + 2 * np.pi]))
    return float(2 * np.pi - gaps.max())


def kasa_start(points: np.ndarray) -> np.ndarray | None:
    """(cx, cy, R) of the algebraic circle x^2 + y^2 + D x + E y + F = 0 by linear least squares."""
    c = points.mean(axis=0)
    q = points - c
    a = np.column_stack([q, np.ones(len(q))])
    b = -(q ** 2).sum(axis=1)
    (d, e, f), *_ = np.linalg.lstsq(a, b, rcond=None)
    r2 = (d * d + e * e) / 4.0 - f
    if not (np.isfinite(r2) and r2 > 0):
        return None
    return np.array([c[0] - d / 2.0, c[1] - e / 2.0, math.sqrt(r2)])


@dataclass(frozen=True)
class _Solution:
    x: np.ndarray
    success: bool
    message: str


_LM_TOL = 1e-8
"""ftol, xtol and gtol: `least_squares`'s defaults."""


def _lm(x0: np.ndarray, points: np.ndarray, cfg: FitConfig) -> _Solution:
    x, _, _, message, info = leastsq(_residuals, x0, args=(points,), Dfun=_jacobian, full_output=True,
                                     ftol=_LM_TOL, xtol=_LM_TOL, gtol=_LM_TOL, maxfev=cfg.max_evaluations)
    return _Solution(np.asarray(x, dtype=np.float64), info in (1, 2, 3, 4), " ".join(str(message).split()))


def fit_circle(points_mm: np.ndarray, config: FitConfig | None = None) -> CircleFit:
    """Circle (or straight line, or nothing) through the (N, 2) skeleton points in mm."""
    cfg = config or FitConfig()
    p = np.asarray(points_mm, dtype=np.float64).reshape(-1, 2)
    p = p[np.all(np.isfinite(p), axis=1)]
    if len(p) < cfg.min_points:
        return CircleFit(DEGENERATE, point_count=len(p), reason=f"{len(p)} skeleton points (< {cfg.min_points})")
    if len(p) > cfg.max_points:
        p = p[np.linspace(0, len(p) - 1, cfg.max_points).astype(np.int64)]
    spread = line_spread_mm(p, cfg)
    if spread < cfg.straight_sagitta_mm:
        return CircleFit(STRAIGHT, point_count=len(p), reason=f"points within {spread:.3f} mm of a line")
    centre0 = p.mean(axis=0)
    x = np.array([centre0[0], centre0[1], np.hypot(*(p - centre0).T).mean()])
    used = p
    for round_ in range(cfg.refits + 1):
        try:
            sol = _lm(x, used, cfg)
            if not sol.success:
                start = kasa_start(used)
                if start is not None:
                    sol = _lm(start, used, cfg)
        except (ValueError, np.linalg.LinAlgError) as exc:
            return CircleFit(NO_FIT, point_count=len(used), reason=f"least squares failed: {exc}")
        if not (sol.success and np.all(np.isfinite(sol.x))):
            return CircleFit(NO_FIT, point_count=len(used), reason=f"no convergence ({sol.message})")
        x = sol.x
        if round_ == cfg.refits:
            break
        keep = _robust_keep(_residuals(x, p), cfg)
        if keep.sum() < cfg.min_points or keep.sum() == len(used):
            break
        used = p[keep]
    radius = abs(float(x[2]))
    centre = x[:2]
    rms = float(np.sqrt(np.mean(_residuals(np.array([*centre, radius]), used) ** 2)))
    if rms > cfg.max_residual_mm:
        return CircleFit(NO_FIT, point_count=len(used), residual_mm=rms,
                         reason=f"points spread {rms:.2f} mm around the circle (> {cfg.max_residual_mm} mm)")
    span = angular_span_rad(used, centre)
    sagitta = radius * (1.0 - math.cos(min(span, np.pi) / 2.0))
    if sagitta < cfg.straight_sagitta_mm:
        return CircleFit(STRAIGHT, point_count=len(used), residual_mm=rms,
                         reason=f"sagitta {sagitta:.3f} mm of a {radius:.0f} mm circle")
    return CircleFit(OK, radius_mm=radius, centre_mm=(float(centre[0]), float(centre[1])), residual_mm=rms,
                     point_count=len(used))
