"""Labels from footage: pair each sensor frame with the footage markers (mm) of the same instant (pure).

A sensor frame and a camera frame show the same shape only when they are close in time and the
actuator was not moving much in between. :func:`pair_labels` takes the sensor stamps and the
footage track (markers in the base frame, mm, the profile's ids, NaN where a marker was not
seen) and, for every sensor frame, either gives its label or the reason it has none, checked
in this order:

- ``missing``: no footage frame close enough (``interpolate``: a footage stamp equal to the
  sensor stamp, or one on each side within ``tolerance_ns``; ``nearest``: the nearest within it);
- ``occluded``: a footage frame it would use lacks one of the profile's markers;
- ``mis_ordered``: the markers are not a plausible strip in base-to-tip order: the chord
  between two neighbours is longer than the arc between them on the inextensible layer (plus
  ``chord_slack``) or shorter than ``min_chord_fraction`` of it, or the fixed base marker is more
  than ``base_tolerance_mm`` from its rest position (two swapped ids, a blob taken for a marker);
- ``too_fast``: a marker moved faster than ``max_speed_mm_s`` around that instant (motion
  blur; the sensor frame and the camera frame would not show the same shape). A lone footage
  frame with no complete neighbour within ``speed_window_ns`` has no speed and is kept;
- ``sensor_outlier`` (:func:`sensor_outliers`, checked first by the caller): a channel further
  outside the profile's input range than the ffnn stage accepts (a spike or a dropped channel);
  the stage would never feed it to the network, and one such row in training bends the input
  scaling of its channel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from softtwin.errors import ConfigError

REASONS = ("missing", "occluded", "mis_ordered", "too_fast", "sensor_outlier")
RANGE_MARGIN = 0.25
"""As `softtwin.model.ffnn_stage.FfnnConfig.range_margin`: the rows the live stage would drop."""


@dataclass(frozen=True)
class PairingConfig:
    mode: str = "interpolate"
    tolerance_ns: int = 60_000_000
    max_speed_mm_s: float = 20.0
    speed_window_ns: int = 250_000_000
    """Neighbouring footage frames farther apart than this are not used for the speed."""
    chord_slack_mm: float = 1.0
    min_chord_fraction: float = 0.5
    base_tolerance_mm: float = 3.0

    def __post_init__(self) -> None:
        if self.mode not in ("interpolate", "nearest"):
            raise ConfigError(f"pairing mode must be interpolate or nearest, got {self.mode!r}")
        if not (self.tolerance_ns > 0 and self.max_speed_mm_s > 0 and self.speed_window_ns > 0):
            raise ConfigError("the tolerance, the speed limit and the speed window must be positive")


@dataclass(frozen=True)
class Strip:
    """What a plausible marker set looks like: rest arc lengths (mm) and the fixed base marker's rest point."""

    rest_s_mm: tuple[float, ...]
    base_rest_mm: tuple[float, float]

    @classmethod
    def from_profile(cls, profile) -> "Strip":
        s = profile.markers.rest_s_mm
        return cls(tuple(float(v) for v in s), (float(s[0]), 0.0))

    @classmethod
    def measured(cls, footage_mm: np.ndarray, nominal: "Strip", min_frames: int = 20) -> "Strip":
        """The strip of this unit as its own footage shows it: markers are glued near, not exactly at, their
        nominal places, so the spacing is the median chord between neighbours over the frames where every
        marker was found, and the base marker's rest point its median position (`nominal` with too few
        frames). A swapped id or a stray blob is still far outside these, a unit's glueing error is not."""
        p = np.asarray(footage_mm, dtype=np.float64)
        full = np.isfinite(p).all(axis=(1, 2)) if p.ndim == 3 else np.zeros(0, dtype=bool)
        if int(full.sum()) < min_frames:
            return nominal
        q = p[full]
        chords = np.median(np.linalg.norm(np.diff(q, axis=1), axis=2), axis=0)
        s0 = nominal.rest_s_mm[0]
        rest = np.concatenate([[s0], s0 + np.cumsum(chords)])
        return cls(tuple(float(v) for v in rest), tuple(float(v) for v in np.median(q[:, 0], axis=0)))


@dataclass
class Pairing:
    labels_mm: np.ndarray
    """(N, M, 2) the label of every sensor frame (NaN where rejected)."""
    reason: np.ndarray
    """(N,) object: "" for a kept frame, else one of REASONS."""

    @property
    def kept(self) -> np.ndarray:
        return self.reason == ""

    def counts(self) -> dict[str, int]:
        return {"kept": int(self.kept.sum()), **{r: int(np.sum(self.reason == r)) for r in REASONS}}


def plausible(points_mm: np.ndarray, strip: Strip, config: PairingConfig) -> np.ndarray:
    """(F, M, 2) marker sets -> (F,) bool: a strip in base-to-tip order (see the module docstring)."""
    p = np.asarray(points_mm, dtype=np.float64)
    arcs = np.diff(np.asarray(strip.rest_s_mm))
    chords = np.linalg.norm(np.diff(p, axis=1), axis=2)
    ok = np.all((chords <= arcs + config.chord_slack_mm) & (chords >= config.min_chord_fraction * arcs), axis=1)
    base = np.linalg.norm(p[:, 0] - np.asarray(strip.base_rest_mm), axis=1) <= config.base_tolerance_mm
    return ok & base


def marker_speed(t_ns: np.ndarray, points_mm: np.ndarray, window_ns: int) -> np.ndarray:
    """(F,) fastest marker speed (mm/s) at each footage frame from its complete neighbours within
    `window_ns` (central where both exist); NaN when neither exists."""
    t = np.asarray(t_ns, dtype=np.int64)
    p = np.asarray(points_mm, dtype=np.float64)
    n = len(t)
    out = np.full(n, np.nan)
    complete = np.all(np.isfinite(p), axis=(1, 2))
    for i in range(n):
        if not complete[i]:
            continue
        lo = i - 1 if i > 0 and complete[i - 1] and t[i] - t[i - 1] <= window_ns else i
        hi = i + 1 if i + 1 < n and complete[i + 1] and t[i + 1] - t[i] <= window_ns else i
        if lo == hi:
            continue
        dt = (t[hi] - t[lo]) / 1e9
        out[i] = float(np.max(np.linalg.norm(p[hi] - p[lo], axis=1)) / dt) if dt > 0 else np.nan
    return out


def pair_labels(sensor_t_ns: np.ndarray, footage_t_ns: np.ndarray, footage_mm: np.ndarray, strip: Strip,
                config: PairingConfig | None = None) -> Pairing:
    """Labels of the sensor frames at `sensor_t_ns` from the footage track (`footage_mm` (F, M, 2), sorted by stamp)."""
    cfg = config or PairingConfig()
    st = np.asarray(sensor_t_ns, dtype=np.int64)
    ft = np.asarray(footage_t_ns, dtype=np.int64)
    fp = np.asarray(footage_mm, dtype=np.float64).reshape(len(ft), len(strip.rest_s_mm), 2)
    n = len(st)
    labels = np.full((n, fp.shape[1], 2), np.nan)
    reason = np.full(n, "missing", dtype=object)
    if len(ft) == 0 or n == 0:
        return Pairing(labels, reason)
    complete = np.all(np.isfinite(fp), axis=(1, 2))
    good_shape = np.zeros(len(ft), dtype=bool)
    good_shape[complete] = plausible(fp[complete], strip, cfg)
    speed = marker_speed(ft, fp, cfg.speed_window_ns)
    hi = np.searchsorted(ft, st, side="left")
    for k in range(n):
        t, h = st[k], hi[k]
        if h < len(ft) and ft[h] == t:
            use, w = [h], [1.0]
        elif cfg.mode == "nearest":
            cand = [i for i in (h - 1, h) if 0 <= i < len(ft)]
            i = min(cand, key=lambda j: abs(int(ft[j]) - int(t)))
            if abs(int(ft[i]) - int(t)) > cfg.tolerance_ns:
                continue
            use, w = [i], [1.0]
        else:
            if h == 0 or h == len(ft) or t - ft[h - 1] > cfg.tolerance_ns or ft[h] - t > cfg.tolerance_ns:
                continue
            a = (t - ft[h - 1]) / (ft[h] - ft[h - 1])
            use, w = [h - 1, h], [1.0 - a, a]
        if not all(complete[i] for i in use):
            reason[k] = "occluded"
            continue
        if not all(good_shape[i] for i in use):
            reason[k] = "mis_ordered"
            continue
        if len(use) == 2:
            dt = (ft[use[1]] - ft[use[0]]) / 1e9
            v = float(np.max(np.linalg.norm(fp[use[1]] - fp[use[0]], axis=1)) / dt)
        else:
            v = speed[use[0]]
        if np.isfinite(v) and v > cfg.max_speed_mm_s:
            reason[k] = "too_fast"
            continue
        labels[k] = sum(wi * fp[i] for wi, i in zip(w, use))
        reason[k] = ""
    return Pairing(labels, reason)


def sensor_outliers(values: np.ndarray, ranges, margin: float = RANGE_MARGIN) -> np.ndarray:
    """(N,) True where a channel lies more than `margin` of its range outside the range."""
    r = np.asarray(ranges, dtype=np.float64)
    span = r[:, 1] - r[:, 0]
    v = np.asarray(values, dtype=np.float64)
    return np.any((v < r[:, 0] - margin * span) | (v > r[:, 1] + margin * span) | ~np.isfinite(v), axis=1)


def configuration_of(sensor_t_ns: np.ndarray, setpoint_t_ns: np.ndarray, setpoint_index: np.ndarray) -> np.ndarray:
    """(N,) the configuration each sensor frame was recorded in: the last set point commanded
    before it (-1 before the first)."""
    order = np.argsort(np.asarray(setpoint_t_ns, dtype=np.int64), kind="stable")
    t = np.asarray(setpoint_t_ns, dtype=np.int64)[order]
    idx = np.asarray(setpoint_index, dtype=np.int64)[order]
    pos = np.searchsorted(t, np.asarray(sensor_t_ns, dtype=np.int64), side="right") - 1
    return np.where(pos >= 0, idx[np.clip(pos, 0, None)], -1)
