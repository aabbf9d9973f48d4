"""Cleaning and hysteresis of a station session (pure: arrays in, arrays and numbers out).

Modalities: `pressure` (bar) and `strain` (V) from sensors/raw, `curvature` (1/mm) from
camera/radius (STRAIGHT = 0; NO_FIT and DEGENERATE frames are missing, counted apart, never
numbers). Each goes through its own Hampel filter (`softtwin.analysis.outliers`).

Hysteresis: every sensor sample is on the loading or the unloading branch: the sign of the last
change of the cleaned pressure larger than `direction_deadband_bar` over `direction_lag` samples
(a hold keeps the branch it arrived on, as a play operator does). Over pressure bins, the median
strain (and camera curvature, paired with the sensor sample by stamp) of each branch; the gap
unloading - loading is the loop's width at that pressure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from softtwin.analysis.load import CurvatureSeries, SessionData
from softtwin.analysis.outliers import DEFAULTS, HampelConfig, HampelResult, hampel
from softtwin.errors import ConfigError

OK, NO_FIT, STRAIGHT, DEGENERATE = 0, 1, 2, 3
UNITS = {"pressure": "bar", "strain": "V", "curvature": "1/mm"}


@dataclass(frozen=True)
class AnalysisConfig:
    filters: dict = field(default_factory=lambda: dict(DEFAULTS))
    """Modality -> HampelConfig (pressure, strain, curvature)."""
    max_pair_gap_ms: float = 50.0
    """A camera (or truth) sample pairs with the sensor sample of nearest stamp at most this far."""
    direction_deadband_bar: float = 0.02
    direction_lag: int = 2
    hysteresis_bins: int = 12
    min_bin_samples: int = 3

    def __post_init__(self) -> None:
        for name in ("pressure", "strain", "curvature"):
            if not isinstance(self.filters.get(name), HampelConfig):
                raise ValueError(f"filters[{name!r}] must be a HampelConfig")
        if not (math.isfinite(self.max_pair_gap_ms) and self.max_pair_gap_ms > 0):
            raise ConfigError("max_pair_gap_ms must be positive")
        if not (self.direction_deadband_bar >= 0 and self.direction_lag >= 1):
            raise ConfigError("direction_deadband_bar must be >= 0 and direction_lag >= 1")
        if self.hysteresis_bins < 2 or self.min_bin_samples < 1:
            raise ConfigError("hysteresis_bins must be >= 2 and min_bin_samples >= 1")

    @classmethod
    def with_overrides(cls, window: int | None = None, k: float | None = None, **kw) -> "AnalysisConfig":
        """The defaults with one window and/or threshold for every modality."""
        filters = {m: replace(c, **{a: v for a, v in (("window", window), ("k", k)) if v is not None})
                   for m, c in DEFAULTS.items()}
        return cls(filters=filters, **kw)


@dataclass
class Modality:
    name: str
    unit: str
    t_ns: np.ndarray
    raw: np.ndarray
    filtered: HampelResult

    @property
    def present(self) -> int:
        return int(np.isfinite(self.raw).sum())


@dataclass
class Branches:
    """One hysteresis loop: medians of y per x bin on each branch."""

    x_name: str
    y_name: str
    bin_centres: np.ndarray
    loading: np.ndarray
    unloading: np.ndarray

    @property
    def gap(self) -> np.ndarray:
        return self.unloading - self.loading

    def summary(self) -> dict:
        g = self.gap[np.isfinite(self.gap)]
        both = np.concatenate([self.loading[np.isfinite(self.loading)], self.unloading[np.isfinite(self.unloading)]])
        span = float(both.max() - both.min()) if len(both) > 1 else 0.0
        if len(g) == 0:
            return {"bins_with_both_branches": 0, "max_gap": None, "mean_gap": None, "max_gap_percent_of_span": None}
        i = int(np.argmax(np.abs(g)))
        return {"bins_with_both_branches": int(len(g)), "max_gap": float(g[i]), "mean_gap": float(g.mean()),
                "max_gap_percent_of_span": float(100 * abs(g[i]) / span) if span > 0 else None,
                "at": float(self.bin_centres[np.isfinite(self.gap)][i])}


@dataclass
class AnalysisResult:
    data: SessionData
    config: AnalysisConfig
    modalities: dict[str, Modality]
    direction: np.ndarray
    """Per sensor sample: +1 loading, -1 unloading, 0 not known yet."""
    camera_pair: np.ndarray | None
    """Per camera sample: index of the paired sensor sample, -1 when none is close enough."""
    camera_status: dict[str, int]
    loops: dict[str, Branches]
    truth: dict | None
    notes: list[str]


def camera_curvature(series: CurvatureSeries) -> np.ndarray:
    """Curvature per camera sample: the fitted value when OK, 0 when STRAIGHT, NaN when the fit failed."""
    c = np.where(series.status == OK, series.curvature_per_mm, np.nan)
    return np.where(series.status == STRAIGHT, 0.0, c)


def pair_by_stamp(t_from: np.ndarray, t_to: np.ndarray, max_gap_ns: int) -> np.ndarray:
    """Index into the sorted `t_to` of the nearest stamp for each of `t_from`, -1 when farther than the gap."""
    if len(t_to) == 0:
        return np.full(len(t_from), -1, dtype=np.int64)
    j = np.clip(np.searchsorted(t_to, t_from), 1, len(t_to) - 1) if len(t_to) > 1 else np.zeros(len(t_from), np.int64)
    if len(t_to) > 1:
        left_closer = np.abs(t_from - t_to[j - 1]) <= np.abs(t_to[j] - t_from)
        j = np.where(left_closer, j - 1, j)
    return np.where(np.abs(t_to[j] - t_from) <= max_gap_ns, j, -1).astype(np.int64)


def loading_direction(pressure: np.ndarray, deadband: float, lag: int) -> np.ndarray:
    d = np.zeros(len(pressure), dtype=np.int8)
    cur = 0
    for i in range(len(pressure)):
        if i >= lag and np.isfinite(pressure[i]) and np.isfinite(pressure[i - lag]):
            step = pressure[i] - pressure[i - lag]
            if step > deadband:
                cur = 1
            elif step < -deadband:
                cur = -1
        d[i] = cur
    return d


def branches(x: np.ndarray, y: np.ndarray, direction: np.ndarray, x_name: str, y_name: str, bins: int,
             min_samples: int) -> Branches:
    ok = np.isfinite(x) & np.isfinite(y) & (direction != 0)
    if ok.sum() < 2:
        nan = np.full(bins, np.nan)
        return Branches(x_name, y_name, nan.copy(), nan.copy(), nan.copy())
    lo, hi = np.percentile(x[ok], [1, 99])
    if hi <= lo:
        hi = lo + 1e-9
    edges = np.linspace(lo, hi, bins + 1)
    k = np.clip(np.digitize(x, edges) - 1, 0, bins - 1)
    load, unload = np.full(bins, np.nan), np.full(bins, np.nan)
    for b in range(bins):
        for sign, out in ((1, load), (-1, unload)):
            sel = ok & (k == b) & (direction == sign)
            if sel.sum() >= min_samples:
                out[b] = np.median(y[sel])
    return Branches(x_name, y_name, 0.5 * (edges[:-1] + edges[1:]), load, unload)


def _truth_errors(data: SessionData, cam: Modality, gap_ns: int) -> dict | None:
    truth = data.curvature.get("truth")
    if truth is None or len(truth) == 0:
        return None
    j = pair_by_stamp(cam.t_ns, truth.t_ns, gap_ns)
    tk = np.where(j >= 0, camera_curvature(truth)[np.maximum(j, 0)], np.nan)
    out = {"pairs": int(np.sum(np.isfinite(tk) & np.isfinite(cam.raw)))}
    for label, values in (("raw", cam.raw), ("cleaned", cam.filtered.cleaned)):
        e = values - tk
        e = e[np.isfinite(e)]
        out[f"{label}_rms_per_mm"] = float(np.sqrt(np.mean(e ** 2))) if len(e) else None
        out[f"{label}_max_per_mm"] = float(np.abs(e).max()) if len(e) else None
    return out


def analyze(data: SessionData, config: AnalysisConfig | None = None) -> AnalysisResult:
    cfg = config or AnalysisConfig()
    notes: list[str] = []
    mods: dict[str, Modality] = {}
    for name in ("pressure", "strain"):
        raw = data.channels[name]
        mods[name] = Modality(name, data.units.get(name) or UNITS[name], data.t_ns, raw, hampel(raw, cfg.filters[name]))
    cam_series = data.curvature.get("camera")
    camera_pair = None
    status_counts = {"ok": 0, "straight": 0, "no_fit": 0, "degenerate": 0}
    if cam_series is not None and len(cam_series):
        raw = camera_curvature(cam_series)
        mods["curvature"] = Modality("curvature", UNITS["curvature"], cam_series.t_ns, raw,
                                     hampel(raw, cfg.filters["curvature"]))
        camera_pair = pair_by_stamp(cam_series.t_ns, data.t_ns, int(cfg.max_pair_gap_ms * 1e6))
        for code, key in ((OK, "ok"), (STRAIGHT, "straight"), (NO_FIT, "no_fit"), (DEGENERATE, "degenerate")):
            status_counts[key] = int(np.sum(cam_series.status == code))
        unpaired = int(np.sum(camera_pair < 0))
        if unpaired:
            notes.append(f"{unpaired} camera samples have no sensor sample within {cfg.max_pair_gap_ms:g} ms")
    else:
        notes.append("no camera/radius stream: the curvature modality and the pressure-radius loop are left out")
    p_clean = mods["pressure"].filtered.cleaned
    direction = loading_direction(p_clean, cfg.direction_deadband_bar, cfg.direction_lag)
    loops = {"pressure-strain": branches(p_clean, mods["strain"].filtered.cleaned, direction, "pressure", "strain",
                                         cfg.hysteresis_bins, cfg.min_bin_samples)}
    if camera_pair is not None:
        ok = camera_pair >= 0
        px = np.where(ok, p_clean[np.maximum(camera_pair, 0)], np.nan)
        dirs = np.where(ok, direction[np.maximum(camera_pair, 0)], 0)
        loops["pressure-curvature"] = branches(px, mods["curvature"].filtered.cleaned, dirs, "pressure", "curvature",
                                               cfg.hysteresis_bins, cfg.min_bin_samples)
    if not (direction == 1).any() or not (direction == -1).any():
        notes.append("the pressure never went both up and down: no hysteresis loop can be drawn")
    truth = _truth_errors(data, mods["curvature"], int(cfg.max_pair_gap_ms * 1e6)) if "curvature" in mods else None
    gaps = np.diff(data.sample_index)
    lost = int(np.sum(np.clip(gaps - 1, 0, None))) if len(gaps) else 0
    if lost:
        notes.append(f"{lost} station samples missing (gaps in sample_index)")
    if data.skipped:
        notes.append("skipped messages: " + ", ".join(f"{k} {v}" for k, v in sorted(data.skipped.items())))
    return AnalysisResult(data, cfg, mods, direction, camera_pair, status_counts, loops, truth, notes)


def summary_dict(result: AnalysisResult) -> dict:
    d = result.data
    mods = {}
    for name, m in result.modalities.items():
        f = m.filtered
        mods[name] = {"unit": m.unit, "samples": int(len(m.raw)), "present": m.present, "outliers": f.count,
                      "outlier_percent": round(100 * f.count / max(m.present, 1), 3),
                      "filter": {"method": "hampel", "window": result.config.filters[name].window,
                                 "k": result.config.filters[name].k,
                                 "min_sigma": result.config.filters[name].min_sigma}}
    return {"robot": d.robot, "samples": int(len(d.t_ns)), "duration_s": round(d.duration_s, 3),
            "camera_frames": d.camera_frames, "camera_status": result.camera_status, "modalities": mods,
            "hysteresis": {k: v.summary() for k, v in result.loops.items()}, "truth": result.truth,
            "notes": list(result.notes)}
