"""The robust outlier filter of `softtwin analyze`: a Hampel identifier per modality (pure numpy).

For every sample x[i], over the centred window of `window` samples (fewer at the ends, missing
values ignored): the median m[i] and the scaled median absolute deviation
s[i] = 1.4826 * median(|x - m[i]|) (1.4826 makes it the standard deviation for Gaussian noise).
x[i] is an outlier when |x[i] - m[i]| > k * max(s[i], min_sigma); the cleaned series replaces it
with m[i].

Why this filter: the station's outliers are short glitches (one 10 Hz sample, a few at most), and a
median over 7 samples ignores up to 3 of them, while a mean (or a low-pass) would smear them
into their neighbours. On a monotone stretch (a pressure step being tracked) the centred median is
the sample itself, so fast but genuine changes are kept. `min_sigma` is the modality's noise
floor (sensor resolution): at rest the MAD of a quantised signal can be 0, and without a floor every
quantisation step would be flagged.

Defaults per modality (at 10 Hz): window 7 (0.7 s), k = 3; min_sigma 0.05 bar for the pressure
(half its 0.1 bar resolution), 0.01 V for the strain, 3e-4 1/mm for the camera curvature (1 % of
the flex finger's full bend).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from softtwin.errors import ConfigError

MAD_SCALE = 1.4826


@dataclass(frozen=True)
class HampelConfig:
    window: int = 7
    k: float = 3.0
    min_sigma: float = 0.0

    def __post_init__(self) -> None:
        if not (isinstance(self.window, int) and self.window >= 3 and self.window % 2 == 1):
            raise ConfigError(f"the Hampel window must be an odd number of samples >= 3, got {self.window!r}")
        if not (math.isfinite(self.k) and self.k > 0):
            raise ConfigError(f"the Hampel threshold k must be positive, got {self.k!r}")
        if not (math.isfinite(self.min_sigma) and self.min_sigma >= 0):
            raise ConfigError(f"min_sigma must be >= 0, got {self.min_sigma!r}")


DEFAULTS = {
    "pressure": HampelConfig(min_sigma=0.05),
    "strain": HampelConfig(min_sigma=0.01),
    "curvature": HampelConfig(min_sigma=3e-4),
}


@dataclass(frozen=True)
class HampelResult:
    outlier: np.ndarray
    """Boolean mask, False where the value is missing."""
    median: np.ndarray
    sigma: np.ndarray
    """The scale used: max(1.4826 MAD, min_sigma)."""
    cleaned: np.ndarray
    """Outliers replaced by the rolling median; missing values stay NaN."""

    @property
    def count(self) -> int:
        return int(self.outlier.sum())

    def score(self, values: np.ndarray) -> np.ndarray:
        """|x - median| / sigma (how many sigmas off), NaN where missing."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.abs(np.asarray(values, dtype=np.float64) - self.median) / self.sigma


def hampel(values, config: HampelConfig | None = None) -> HampelResult:
    """The Hampel identifier over a 1-D series (NaN = missing)."""
    cfg = config or HampelConfig()
    x = np.asarray(values, dtype=np.float64)
    if x.ndim != 1:
        raise ValueError(f"expected a 1-D series, got shape {x.shape}")
    n = len(x)
    if n == 0:
        empty = np.zeros(0)
        return HampelResult(np.zeros(0, dtype=bool), empty, empty, empty)
    half = cfg.window // 2
    padded = np.concatenate([np.full(half, np.nan), x, np.full(half, np.nan)])
    win = sliding_window_view(padded, cfg.window)
    valid = np.isfinite(win).any(axis=1)
    med = np.full(n, np.nan)
    mad = np.full(n, np.nan)
    if valid.any():
        med[valid] = np.nanmedian(win[valid], axis=1)
        mad[valid] = np.nanmedian(np.abs(win[valid] - med[valid, None]), axis=1)
    sigma = np.maximum(MAD_SCALE * np.nan_to_num(mad, nan=0.0), cfg.min_sigma)
    with np.errstate(invalid="ignore"):
        out = np.isfinite(x) & (np.abs(x - med) > cfg.k * sigma)
    cleaned = np.where(out, med, x)
    return HampelResult(out, med, sigma, cleaned)
