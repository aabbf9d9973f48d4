"""The shape stage's core: MarkerSet -> Spline + ArmaturePose, `step(message) -> messages | None`, no Zenoh.

Every output keeps the header stamp of the sensor sample it derives from; `armature_message` is the one
place an ArmaturePose is built, for this stage, the sources' truth and the holistic network alike.
"""

from __future__ import annotations

import numpy as np

from softtwin.profiles import RobotProfile
from softtwin.shape.armature import ArmatureSolver


def armature_message(header: dict, profile: RobotProfile, positions_mm: np.ndarray, quaternions: np.ndarray,
                     parameter_names: list[str] | tuple[str, ...] = (), parameters=(), free_indices=()) -> dict:
    return {"header": header, "bone_names": profile.bone_names, "parent_indices": profile.parent_indices,
            "relative_to_parent": False, "positions_mm": np.asarray(positions_mm, dtype=np.float64),
            "orientations_xyzw": np.asarray(quaternions, dtype=np.float64),
            "parameter_names": list(parameter_names), "parameters": np.asarray(parameters, dtype=np.float64),
            "free_parameter_indices": np.asarray(free_indices, dtype=np.uint32)}


class ShapeCore:
    """Markers -> the arc-length spline and the bone poses (the paper's method)."""

    outputs = ("spline", "armature")

    def __init__(self, profile: RobotProfile, marker_s_mm: tuple[float, ...] | None = None) -> None:
        """`marker_s_mm`: where the markers sit on this unit, as measured at calibration (the bones are placed
        from them); None: the profile's nominal places."""
        self.profile = profile
        self.core = (ArmatureSolver(profile) if marker_s_mm is None
                     else ArmatureSolver(profile, marker_rest_s_mm=tuple(float(s) for s in marker_s_mm)))
        self.marker_s_mm = self.core.config.marker_rest_s_mm
        self.dims = profile.markers.dims
        self.rejected = 0
        layout = self.core.layout
        self._names = list(layout.parameter_names)
        self._free_idx = np.asarray(layout.free_indices, dtype=np.uint32)

    def step(self, message: dict) -> dict | None:
        dims = int(message["dims"])
        pos = np.asarray(message["positions"], dtype=np.float64)
        if dims != self.dims or pos.size != self.profile.markers.count * dims or not np.isfinite(pos).all():
            self.rejected += 1
            return None
        try:
            result = self.core.solve(pos.reshape(-1, dims))
        except ValueError:  # SplineError: coincident or degenerate markers from a bad network output
            self.rejected += 1
            return None
        header = message["header"]
        spline = {"header": header, "parameterisation": "arc_length", "dims": dims,
                  "length_mm": float(result.length_mm), "knot_s_mm": result.knot_s_mm,
                  "sample_s_mm": result.sample_s_mm, "points_mm": result.sample_points_mm,
                  "tangents": result.sample_tangents}
        armature = armature_message(header, self.profile, result.bone_positions_mm, result.bone_quaternions_xyzw,
                                    self._names, result.packed, self._free_idx)
        return {"spline": spline, "armature": armature}
