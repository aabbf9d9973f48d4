"""Message-level stage cores: `step(message) -> message(s) | None`, pure, no Zenoh.

`ffnn` lives in softtwin.model.ffnn_stage; here are `shape` (MarkerSet ->
Spline + ArmaturePose) and `skin` (ArmaturePose -> MeshVertices). Every
output keeps the header stamp of the sensor sample it derives from.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from softtwin.profiles import RobotProfile
from softtwin.shape import ShapeCore
from softtwin.skin.lbs import LinearBlendSkinning
from softtwin.skin.profile_rig import profile_rig


def armature_message(header: dict, profile: RobotProfile, positions_mm: np.ndarray, quaternions: np.ndarray,
                     parameter_names: list[str] | tuple[str, ...] = (), parameters=(), free_indices=()) -> dict:
    return {"header": header, "bone_names": profile.bone_names, "parent_indices": profile.parent_indices,
            "relative_to_parent": False, "positions_mm": np.asarray(positions_mm, dtype=np.float64),
            "orientations_xyzw": np.asarray(quaternions, dtype=np.float64),
            "parameter_names": list(parameter_names), "parameters": np.asarray(parameters, dtype=np.float64),
            "free_parameter_indices": np.asarray(free_indices, dtype=np.uint32)}


class ShapeStageCore:
    """Markers -> the arc-length spline and the bone poses (the paper's method)."""

    outputs = ("spline", "armature")

    def __init__(self, profile: RobotProfile) -> None:
        self.profile = profile
        self.core = ShapeCore(profile)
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


@dataclass(frozen=True)
class SkinConfig:
    vertices: int
    max_rate_hz: float = 30.0

    def __post_init__(self) -> None:
        if self.vertices < 100:
            raise ValueError("mesh needs at least 100 vertices")
        if self.max_rate_hz <= 0:
            raise ValueError("mesh rate must be positive")


class SkinStageCore:
    """Bone poses -> skinned vertices, at most `max_rate_hz` in sensor time (latest pose wins)."""

    outputs = ("mesh",)

    def __init__(self, profile: RobotProfile, config: SkinConfig) -> None:
        self.profile = profile
        self.config = config
        self.rig = profile_rig(profile, config.vertices)
        self.skinning = LinearBlendSkinning(self.rig)
        self.mesh_id = f"{profile.name}-{self.rig.rest_positions_mm.shape[0]}"
        self._period_ns = int(1e9 / config.max_rate_hz)
        self._last_ns: int | None = None
        self._out = np.empty((self.rig.rest_positions_mm.shape[0], 3), dtype=np.float32)
        self.skipped = 0
        self.rejected = 0

    def topology_message(self, header: dict) -> dict:
        rest = self.rig.rest_positions_mm
        return {"header": header, "mesh_id": self.mesh_id, "vertex_count": rest.shape[0],
                "triangle_indices": self.rig.triangles.astype(np.uint32).ravel(),
                "rest_positions_mm": rest.astype(np.float32).ravel()}

    def step(self, message: dict) -> dict | None:
        n_bones = len(self.profile.bones)
        pos = np.asarray(message["positions_mm"], dtype=np.float64)
        quat = np.asarray(message["orientations_xyzw"], dtype=np.float64)
        if pos.size != n_bones * 3 or quat.size != n_bones * 4 or not (np.isfinite(pos).all()
                                                                       and np.isfinite(quat).all()):
            self.rejected += 1  # wrong bone count or NaN: counted, never raised
            return None
        pos, quat = pos.reshape(n_bones, 3), quat.reshape(n_bones, 4)
        stamp = message["header"]["stamp"]
        t_ns = int(stamp["sec"]) * 1_000_000_000 + int(stamp["nanosec"])
        if self._last_ns is not None and 0 <= t_ns - self._last_ns < self._period_ns:
            self.skipped += 1
            return None
        self._last_ns = t_ns
        verts = self.skinning.deform_pose(pos, quat, out=self._out)
        return {"header": message["header"], "mesh_id": self.mesh_id, "vertex_count": verts.shape[0],
                "positions_mm": verts.ravel()}
