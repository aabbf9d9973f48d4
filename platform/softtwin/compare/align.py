"""Time alignment of a reconstruction and its ground truth (pure functions).

With stamps (every softtwin stream carries the acquisition time of its source sample),
truth and reconstruction are paired by stamp: the reconstruction is interpolated linearly at
each truth stamp between its two neighbours, and a truth sample farther than `max_gap_ns`
from any reconstruction is left unpaired. A video file has no stamps, only frame times from
its start: the offset between the two clocks is either given or estimated by
cross-correlating the motion seen in both (the speed of the markers), which needs no
calibration because correlation ignores the scale between pixels and millimetres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def interpolate_at(t_ns: np.ndarray, values: np.ndarray, query_ns: np.ndarray,
                   max_gap_ns: int) -> np.ndarray:
    """`values` (N, ...) sampled at sorted `t_ns`, linearly interpolated at `query_ns` (M,).

    A query with no sample within `max_gap_ns` on both sides (or outside the range by more than
    that) gives NaN rows; an exact stamp gives the sample itself."""
    t = np.asarray(t_ns, dtype=np.int64)
    q = np.asarray(query_ns, dtype=np.int64)
    v = np.asarray(values, dtype=np.float64)
    out = np.full((len(q),) + v.shape[1:], np.nan)
    if len(t) == 0 or len(q) == 0:
        return out
    hi = np.searchsorted(t, q, side="left")
    exact = (hi < len(t)) & (t[np.minimum(hi, len(t) - 1)] == q)
    out[exact] = v[hi[exact]]
    inner = ~exact & (hi > 0) & (hi < len(t))
    if inner.any():
        i1 = hi[inner]
        i0 = i1 - 1
        t0, t1 = t[i0], t[i1]
        ok = (t1 - t0) <= 2 * max_gap_ns
        w = ((q[inner] - t0) / np.maximum(t1 - t0, 1)).astype(np.float64)
        w = w.reshape((-1,) + (1,) * (v.ndim - 1))
        vals = v[i0] * (1 - w) + v[i1] * w
        idx = np.flatnonzero(inner)
        out[idx[ok]] = vals[ok]
    edge = ~exact & ((hi == 0) | (hi == len(t)))
    if edge.any():
        nearest = np.clip(hi[edge] - (hi[edge] == len(t)), 0, len(t) - 1)
        close = np.abs(t[nearest] - q[edge]) <= max_gap_ns
        idx = np.flatnonzero(edge)
        out[idx[close]] = v[nearest[close]]
    return out


def motion_signal(t_s: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Speed of the markers' centroid (units/s) at each sample: a scale-free fingerprint of the motion."""
    t = np.asarray(t_s, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)
    if len(t) < 3:
        return np.zeros(len(t))
    c = np.nanmean(p.reshape(len(t), -1, p.shape[-1]), axis=1)
    c = _fill_nan(t, c)
    v = np.gradient(c, t, axis=0)
    return np.linalg.norm(v, axis=1)


def _fill_nan(t: np.ndarray, c: np.ndarray) -> np.ndarray:
    out = c.copy()
    for j in range(c.shape[1]):
        bad = ~np.isfinite(c[:, j])
        if bad.all():
            out[:, j] = 0.0
        elif bad.any():
            out[bad, j] = np.interp(t[bad], t[~bad], c[~bad, j])
    return out


@dataclass(frozen=True)
class OffsetEstimate:
    """`offset_s`: add it to a query (video) time to get the reference (recording) time."""

    offset_s: float
    correlation: float
    """Pearson correlation of the two motion signals at the offset (1 = identical shape)."""
    overlap_s: float
    runner_up: float
    """Best correlation at least `1 s` away from the peak: close to `correlation` means ambiguous."""


def _correlations(ref_t: np.ndarray, ref_v: np.ndarray, q_t: np.ndarray, q_v: np.ndarray,
                  lags: np.ndarray, min_overlap: int) -> np.ndarray:
    out = np.full(len(lags), -np.inf)
    for start in range(0, len(lags), 256):
        chunk = lags[start:start + 256]
        tq = q_t[None, :] + chunk[:, None]
        inside = (tq >= ref_t[0]) & (tq <= ref_t[-1])
        r = np.interp(tq, ref_t, ref_v)
        for k in range(len(chunk)):
            m = inside[k]
            n = int(m.sum())
            if n < min_overlap:
                continue
            a, b = q_v[m], r[k, m]
            a = a - a.mean()
            b = b - b.mean()
            den = np.sqrt((a * a).sum() * (b * b).sum())
            out[start + k] = float((a * b).sum() / den) if den > 0 else -np.inf
    return out


def estimate_offset(ref_t_s: np.ndarray, ref_signal: np.ndarray, query_t_s: np.ndarray, query_signal: np.ndarray,
                    max_lag_s: float, min_overlap_fraction: float = 0.5) -> OffsetEstimate:
    """The lag L maximising corr(query(t), ref(t + L)), searched over |L - L0| <= max_lag_s,
    where L0 lines up the two starts; coarse grid at the query's sample period / 2, then refined
    to 1 % of a period and a parabola through the top three."""
    ref_t = np.asarray(ref_t_s, dtype=np.float64)
    q_t = np.asarray(query_t_s, dtype=np.float64)
    ref_v = np.asarray(ref_signal, dtype=np.float64)
    q_v = np.asarray(query_signal, dtype=np.float64)
    if len(ref_t) < 4 or len(q_t) < 4:
        raise ValueError("too few samples to estimate an offset (need 4 on each side)")
    if not max_lag_s > 0:
        raise ValueError("max_lag_s must be positive")
    period = float(np.median(np.diff(q_t)))
    if not period > 0:
        raise ValueError("query times must increase")
    min_overlap = max(4, int(min_overlap_fraction * len(q_t)))
    center = ref_t[0] - q_t[0]
    coarse = center + np.arange(-max_lag_s, max_lag_s + period / 2, period / 2)
    r = _correlations(ref_t, ref_v, q_t, q_v, coarse, min_overlap)
    if not np.isfinite(r).any():
        raise ValueError("the two signals do not overlap enough at any offset "
                         f"(need {min_overlap} of {len(q_t)} query samples inside the reference)")
    best = coarse[int(np.argmax(r))]
    fine = best + np.arange(-period, period + period / 200, period / 100)
    rf = _correlations(ref_t, ref_v, q_t, q_v, fine, min_overlap)
    k = int(np.argmax(rf))
    lag = fine[k]
    if 0 < k < len(fine) - 1 and np.isfinite(rf[k - 1:k + 2]).all():
        y0, y1, y2 = rf[k - 1], rf[k], rf[k + 1]
        den = y0 - 2 * y1 + y2
        if den < 0:
            lag += 0.5 * (y0 - y2) / den * (fine[1] - fine[0])
    far = np.abs(coarse - lag) >= 1.0
    runner_up = float(np.max(r[far])) if far.any() and np.isfinite(r[far]).any() else float("nan")
    tq = q_t + lag
    overlap = float(min(tq[-1], ref_t[-1]) - max(tq[0], ref_t[0]))
    return OffsetEstimate(offset_s=float(lag), correlation=float(rf[k]), overlap_s=max(overlap, 0.0),
                          runner_up=runner_up)
