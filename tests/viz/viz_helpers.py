"""Helpers of the viz tests (a uniquely named module: test folders share one import path)."""

from __future__ import annotations

import numpy as np


def bent_markers(profile, k: float) -> np.ndarray:
    """The profile's markers on an arc of radius 60 + k mm after the rigid base (2-D, bending plane)."""
    s = np.array(profile.markers.rest_s_mm)
    r = 60.0 + k
    th = np.clip((s - 15.0) / r, 0.0, None)
    x = np.where(s <= 15.0, s, 15.0 + r * np.sin(th))
    y = np.where(s <= 15.0, 0.0, r * (1 - np.cos(th)))
    return np.c_[x, y].ravel()
