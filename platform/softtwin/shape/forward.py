"""Marker positions recovered from bone poses by forward kinematics, so any armature can be scored on markers.

The holistic variant publishes no markers; to compare it with the marker variant on the same
truth, each marker is placed on the armature at its rest arc length: between two consecutive bones
(by rest arc length) the chain is a constant-curvature arc from the first bone's origin, turning
from its heading to the next bone's (the same model as `ArmatureSolver.pose_from_free`), and beyond the
last bone it runs straight along that bone. A marker at a bone's rest arc length is that bone's
origin, which is the case of every marker of `bellows-finger`. Non-planar armatures are
interpolated linearly between bone origins (no heading in the bending plane to follow).
"""

from __future__ import annotations

import numpy as np

from softtwin.shape.armature import quaternion_x_axis


class ArmatureMarkers:
    """`ArmatureMarkers(profile)(positions (B, 3), quaternions (B, 4)) -> markers (M, 3)` in the base frame."""

    def __init__(self, profile) -> None:
        bone_s = np.array([b.rest_s_mm for b in profile.bones], dtype=np.float64)
        self._order = np.argsort(bone_s, kind="stable")
        self._bone_s = bone_s[self._order]
        self._marker_s = np.asarray(profile.markers.rest_s_mm, dtype=np.float64)
        self._planar = profile.markers.dims == 2
        self._k = np.clip(np.searchsorted(self._bone_s, self._marker_s, side="right") - 1, 0, len(bone_s) - 1)

    def __call__(self, positions_mm, quaternions_xyzw) -> np.ndarray:
        p = np.asarray(positions_mm, dtype=np.float64).reshape(-1, 3)[self._order]
        t = quaternion_x_axis(np.asarray(quaternions_xyzw, dtype=np.float64).reshape(-1, 4)[self._order])
        out = np.empty((len(self._marker_s), 3))
        last = len(self._bone_s) - 1
        for m, (s, k) in enumerate(zip(self._marker_s, self._k)):
            ds = s - self._bone_s[k]
            if k == last or ds <= 0.0:
                out[m] = p[k] + ds * t[k]
                continue
            span = self._bone_s[k + 1] - self._bone_s[k]
            f = ds / span
            if not self._planar:
                out[m] = p[k] + f * (p[k + 1] - p[k])
                continue
            th0 = np.arctan2(t[k, 1], t[k, 0])
            turn = np.angle(np.exp(1j * (np.arctan2(t[k + 1, 1], t[k + 1, 0]) - th0)))
            dth = f * turn
            chord = ds * np.sinc(dth / (2.0 * np.pi))
            mid = th0 + 0.5 * dth
            out[m] = p[k] + chord * np.array([np.cos(mid), np.sin(mid), 0.0])
        return out
