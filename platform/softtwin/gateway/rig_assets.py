"""What the gateway serves about a profile's rig: bone names, parents, rest pose (local, Unity) and the .glb.

Built once per profile at start (the procedural rig takes about 0.1 s); the glb is the one
`softtwin.skin.gltf` exports for the profile, so its bone names equal the armature's.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np

from softtwin.gateway.coords import unity_local_poses
from softtwin.gateway.formats import rig_json
from softtwin.profiles.framing import bending_range, envelope_mm
from softtwin.rigs import mesh_rig
from softtwin.shape.armature import matrix_quaternions
from softtwin.skin.gltf import MM_TO_M, SOFTTWIN_TO_GLTF, rig_to_glb_bytes


@dataclass(frozen=True, eq=False)
class RigAssets:
    profile: str
    names: tuple[str, ...]
    parents: tuple[int, ...]
    rest_positions_m: np.ndarray
    rest_quaternions: np.ndarray
    glb: bytes
    vertices: int
    bend_box_m: tuple[tuple[float, float, float], tuple[float, float, float]] = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    """min and max corners of all the body covers from straight to fully bent (glTF frame, m): the page frames it"""

    @property
    def sha256(self) -> str:
        return hashlib.sha256(self.glb).hexdigest()

    @staticmethod
    def glb_path(robot: str) -> str:
        return f"/rig/{robot}.glb"

    def rig_payload(self, robot: str) -> bytes:
        mesh = {"format": "glb", "path": self.glb_path(robot), "sha256": self.sha256, "vertices": self.vertices,
                "bend_box_m": {"min": list(self.bend_box_m[0]), "max": list(self.bend_box_m[1])}}
        return rig_json(robot, self.profile, self.names, self.parents, self.rest_positions_m, self.rest_quaternions,
                        mesh)


def rig_assets(profile, vertices: int | None = None) -> RigAssets:
    """The assets of a profile's procedural rig (bind pose = rest pose of the armature)."""
    rig = mesh_rig(profile, vertices=vertices)
    bind = rig.bind_matrices
    p, q = unity_local_poses(bind[:, :3, 3], matrix_quaternions(bind[:, :3, :3]), rig.parents,
                             relative_to_parent=False)
    lo, hi = envelope_mm(bending_range(profile))
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    corners = corners @ SOFTTWIN_TO_GLTF.T * MM_TO_M
    box = (tuple(map(float, corners.min(axis=0))), tuple(map(float, corners.max(axis=0))))
    return RigAssets(profile=profile.name, names=tuple(rig.bone_names), parents=tuple(rig.parents),
                     rest_positions_m=p, rest_quaternions=q, glb=rig_to_glb_bytes(rig), vertices=rig.n_vertices,
                     bend_box_m=box)
