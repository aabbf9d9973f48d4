"""The shape stage: an arc-length spline through the markers and the bones placed on it.

``ArmatureSolver(profile).solve(markers_mm)`` is the array-level algorithm, ``stage.ArmatureSolver`` the
stage's core; see ``armature`` for the frame, quaternion and packing conventions and ``spline`` for the fit.
"""

from softtwin.shape.armature import (
    POSE_FIELDS,
    ArmatureSolver,
    PoseLayout,
    ShapeConfig,
    ShapeConfigError,
    ShapeResult,
    pose_matrices,
)
from softtwin.shape.spline import ArcLengthSpline, SplineError, fit_spline

__all__ = ["POSE_FIELDS", "ArcLengthSpline", "PoseLayout", "ShapeConfig", "ShapeConfigError", "ArmatureSolver",
           "ShapeResult", "SplineError", "fit_spline", "pose_matrices"]
