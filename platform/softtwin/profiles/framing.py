"""Where a viewer's camera looks so the whole actuator is in view over its whole bending range. Pure.

The base frame has x along the actuator and y toward the side it bends to; the bending plane is x-y.
The centreline is sampled at every bend from straight to the profile's maximum (a rigid base, a
constant-curvature bending section, a rigid tip), padded by the body's thickness; the eye sits on
+z, perpendicular to the bending plane, far enough back for that box to fit the field of view, with +y
(the bend) up on screen. Rerun's blueprint (`softtwin.view.blueprint`) and the WebXR page
(`softtwin.gateway`) both use it, so it lives with the profiles below them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

RERUN_FOV_Y_DEG = 55.0  # the Rerun 3D view's vertical field of view


@dataclass(frozen=True)
class BendingRange:
    """The actuator's centreline geometry: bending between arc lengths `bend_start_mm` and `bend_end_mm`
    by up to `max_bend_rad` in all; `length_mm` to the tip; `thickness_mm` across."""

    bend_start_mm: float
    bend_end_mm: float
    length_mm: float
    max_bend_rad: float
    thickness_mm: float

    def __post_init__(self) -> None:
        if not 0 <= self.bend_start_mm < self.bend_end_mm <= self.length_mm:
            raise ValueError("the bending section must lie inside the actuator (0 <= start < end <= length)")
        if not self.max_bend_rad > 0 or not self.thickness_mm >= 0:
            raise ValueError("the bending range must be positive and the thickness not negative")


@dataclass(frozen=True)
class Framing:
    """A camera: eye position, the point looked at and the up direction, base frame, mm; and the box
    (min and max corners) it was made to show."""

    eye_mm: tuple[float, float, float]
    target_mm: tuple[float, float, float]
    up: tuple[float, float, float]
    box_min_mm: tuple[float, float, float]
    box_max_mm: tuple[float, float, float]


def bending_range(profile) -> BendingRange:
    """The `BendingRange` of a robot profile (a bellows actuator or a single-chamber one)."""
    a = profile.actuator
    if hasattr(a, "bellows"):
        start, end, bend = a.base_length_mm, a.base_length_mm + a.bellows * a.bellow_pitch_mm, \
            a.bellows * a.max_bend_rad_per_bellow
    else:
        start, end = a.arc_start_mm, a.arc_end_mm
        bend = a.max_curvature_per_mm * a.chamber_length_mm
    return BendingRange(start, end, a.length_mm, bend, max(a.width_mm, a.height_mm))


def centreline_mm(r: BendingRange, bend_rad: float, samples: int = 16) -> np.ndarray:
    """(N, 2) x-y points of the centreline bent by `bend_rad` in all (constant curvature over the section)."""
    section = r.bend_end_mm - r.bend_start_mm
    s = np.linspace(0.0, section, samples)
    if abs(bend_rad) < 1e-9:
        arc = np.column_stack([s, np.zeros_like(s)])
    else:
        radius = section / bend_rad
        phi = s / radius
        arc = np.column_stack([radius * np.sin(phi), radius * (1 - np.cos(phi))])
    arc[:, 0] += r.bend_start_mm
    tip_dir = np.array([math.cos(bend_rad), math.sin(bend_rad)])
    tip = arc[-1] + np.outer(np.linspace(0.0, r.length_mm - r.bend_end_mm, 4), tip_dir)
    return np.vstack([[0.0, 0.0], arc, tip])


def envelope_mm(r: BendingRange, steps: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """(min, max) x-y-z corners of everything the body covers from straight to fully bent."""
    pts = np.vstack([centreline_mm(r, f * r.max_bend_rad) for f in np.linspace(0.0, 1.0, steps)])
    pad = r.thickness_mm  # the body lies on one side of the layer the centreline follows: its whole height
    lo = np.append(pts.min(axis=0) - pad, -pad)
    hi = np.append(pts.max(axis=0) + pad, pad)
    return lo, hi


def frame(r: BendingRange, *, fov_y_deg: float = RERUN_FOV_Y_DEG, aspect: float = 1.0,
          margin: float = 1.25) -> Framing:
    """Eye on +z over the envelope's centre, far enough for the envelope (times `margin`) to fit a view of
    vertical field `fov_y_deg` and width/height `aspect` (assume the narrowest the view may get)."""
    if not 0 < fov_y_deg < 180 or not aspect > 0 or not margin >= 1:
        raise ValueError("field of view in (0, 180) degrees, a positive aspect and a margin of at least 1")
    lo, hi = envelope_mm(r)
    centre = (lo + hi) / 2
    half_x, half_y = (hi[0] - lo[0]) / 2 * margin, (hi[1] - lo[1]) / 2 * margin
    tan_y = math.tan(math.radians(fov_y_deg) / 2)
    tan_x = tan_y * aspect
    distance = max(half_x / tan_x, half_y / tan_y) + hi[2]
    eye = (float(centre[0]), float(centre[1]), float(centre[2] + distance))
    target = (float(centre[0]), float(centre[1]), float(centre[2]))
    return Framing(eye, target, (0.0, 1.0, 0.0), tuple(map(float, lo)), tuple(map(float, hi)))
