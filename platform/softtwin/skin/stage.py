"""The skin stage's core: ArmaturePose -> MeshVertices by linear blend skinning, no Zenoh.

The rig (mesh, bones, weights) is passed in: which rig a robot has is its rig plug-in's decision
(``softtwin.rigs``), not the skin stage's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from softtwin.errors import ConfigError
from softtwin.profiles import RobotProfile
from softtwin.skin.lbs import LinearBlendSkinning
from softtwin.skin.rig import Rig

HEAVY_VERTICES = 20_000
"""From this many vertices a skin step (0.3-0.6 ms at 100 k) runs off the fused chain's thread."""


@dataclass(frozen=True)
class SkinConfig:
    vertices: int
    max_rate_hz: float = 30.0

    def __post_init__(self) -> None:
        if self.vertices < 100:
            raise ConfigError("mesh needs at least 100 vertices")
        if self.max_rate_hz <= 0:
            raise ConfigError("mesh rate must be positive")


class SkinCore:
    """Bone poses -> skinned vertices, at most `max_rate_hz` in sensor time (latest pose wins)."""

    outputs = ("mesh",)

    def __init__(self, profile: RobotProfile, config: SkinConfig, rig: Rig) -> None:
        self.profile = profile
        self.config = config
        self.rig = rig
        self.skinning = LinearBlendSkinning(self.rig)
        self.mesh_id = f"{profile.name}-{self.rig.rest_positions_mm.shape[0]}"
        self._period_ns = int(1e9 / config.max_rate_hz)
        self._last_ns: int | None = None
        self._out = np.empty((self.rig.rest_positions_mm.shape[0], 3), dtype=np.float32)
        self.skipped = 0
        self.rejected = 0

    @property
    def heavy(self) -> bool:
        """Dense enough (20 k vertices or more) that a fused chain skins on a thread of its own."""
        return self.rig.rest_positions_mm.shape[0] >= HEAVY_VERTICES

    def topology_message(self, header: dict) -> dict:
        rest = self.rig.rest_positions_mm
        return {"header": header, "mesh_id": self.mesh_id, "vertex_count": rest.shape[0],
                "triangle_indices": self.rig.triangles.astype(np.uint32).ravel(),
                "rest_positions_mm": rest.astype(np.float32).ravel()}

    def step(self, message: dict) -> dict | None:
        admitted = self.admit(message)
        return None if admitted is None else self.deform(admitted)

    def admit(self, message: dict):
        """The cheap half of `step`: checks and the rate limit; what `deform` needs, or None (skipped or
        rejected, counted). The fused chain admits on its own thread and deforms on the skin's."""
        n_bones = len(self.profile.bones)
        pos = np.asarray(message["positions_mm"], dtype=np.float64)
        quat = np.asarray(message["orientations_xyzw"], dtype=np.float64)
        if pos.size != n_bones * 3 or quat.size != n_bones * 4 or not (np.isfinite(pos).all()
                                                                       and np.isfinite(quat).all()):
            self.rejected += 1  # wrong bone count or NaN: counted, never raised
            return None
        stamp = message["header"]["stamp"]
        t_ns = int(stamp["sec"]) * 1_000_000_000 + int(stamp["nanosec"])
        if self._last_ns is not None and 0 <= t_ns - self._last_ns < self._period_ns:
            self.skipped += 1
            return None
        self._last_ns = t_ns
        return pos.reshape(n_bones, 3), quat.reshape(n_bones, 4), message["header"]

    def deform(self, admitted) -> dict:
        """The heavy half of `step`: skin the admitted pose (into a buffer reused by the next call)."""
        pos, quat, header = admitted
        verts = self.skinning.deform_pose(pos, quat, out=self._out)
        return {"header": header, "mesh_id": self.mesh_id, "vertex_count": verts.shape[0],
                "positions_mm": verts.ravel()}
