"""The constant-curvature armature of a single-chamber actuator: one curvature -> every bone pose.

Frames and units as in ``softtwin.shape.armature`` (base frame, x along the actuator at rest, y
toward the bend, mm, quaternions (x, y, z, w)). The chamber's neutral axis (its strain-limiting
layer, y = 0) bends as one circular arc of curvature ``k`` (1/mm, > 0 bends toward +y) starting at
rest arc length ``s0 = arc_start_mm`` with length ``L``; the rigid base before it never moves. A
point at arc length ``u`` along the chamber lies at

    x = s0 + sin(k u) / k,    y = (1 - cos(k u)) / k,    tangent angle theta = k u

(the straight limit k -> 0 is x = s0 + u, y = 0, evaluated without dividing by k). Bones:

* **fixed** (rigid, at or before ``s0``): the rest pose, origin ``(s, 0, 0)``, identity;
* **segment** (non-rigid): origin on the arc at ``u = s - s0``, rotated by ``theta = k u`` about +z;
* **tip** (rigid, at or beyond the chamber's end): rigidly attached to the end of the arc,
  origin ``arc(L) + (s - s0 - L) * t(L)``, rotated by ``k L``.

At ``k = 0`` every bone is at ``(rest_s_mm, 0, 0)`` with identity orientation: the bind pose of the
procedural rig (``softtwin.skin.flex_mesh``).

``ArcCore.step`` is the stage core (`radius` or `camera/radius` Curvature ->
`armature` ArmaturePose). STRAIGHT gives the straight pose; NO_FIT and DEGENERATE give no output
(the last pose stays on the bus) and are counted, as are malformed messages.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from softtwin.errors import SofttwinError
from softtwin.profiles.profile import ChamberSpec
from softtwin.shape.armature import POSE_FIELDS

STATUS_OK, STATUS_NO_FIT, STATUS_STRAIGHT, STATUS_DEGENERATE = 0, 1, 2, 3
CURVATURE_PARAMETER = "arc.curvature_per_mm"


class ConstantCurvatureError(SofttwinError, ValueError):
    """A bone layout or a curvature the constant-curvature armature cannot place."""


@dataclass(frozen=True)
class ArcConfig:
    """The bones and the chamber (``ArcConfig.from_profile`` for a single-chamber profile)."""

    bone_names: tuple[str, ...]
    parents: tuple[int, ...]
    bone_rest_s_mm: tuple[float, ...]
    bone_rigid: tuple[bool, ...]
    arc_start_mm: float
    arc_length_mm: float
    frame_id: str = "base"

    def __post_init__(self) -> None:
        b = len(self.bone_names)
        if b == 0 or not (len(self.parents) == len(self.bone_rest_s_mm) == len(self.bone_rigid) == b):
            raise ConstantCurvatureError("bone_names, parents, bone_rest_s_mm and bone_rigid need one entry per bone")
        if not self.arc_length_mm > 0 or self.arc_start_mm < 0:
            raise ConstantCurvatureError("the arc needs a positive length and a start >= 0")
        end = self.arc_start_mm + self.arc_length_mm
        for name, s, rigid in zip(self.bone_names, self.bone_rest_s_mm, self.bone_rigid):
            if not rigid and not (self.arc_start_mm - 1e-9 <= s <= end + 1e-9):
                raise ConstantCurvatureError(f"bone {name} is not rigid but lies outside the chamber "
                                             f"[{self.arc_start_mm}, {end}] mm")
            if rigid and self.arc_start_mm + 1e-9 < s < end - 1e-9:
                raise ConstantCurvatureError(f"bone {name} is rigid but lies inside the chamber")

    @classmethod
    def from_profile(cls, profile) -> "ArcConfig":
        if not isinstance(profile.actuator, ChamberSpec):
            raise ConstantCurvatureError(f"profile {profile.name} is not a single-chamber (constant-curvature) robot")
        act = profile.actuator
        return cls(bone_names=tuple(profile.bone_names), parents=tuple(profile.parent_indices),
                   bone_rest_s_mm=tuple(float(b.rest_s_mm) for b in profile.bones),
                   bone_rigid=tuple(bool(b.rigid) for b in profile.bones),
                   arc_start_mm=float(act.arc_start_mm), arc_length_mm=float(act.chamber_length_mm))

    @property
    def arc_end_mm(self) -> float:
        return self.arc_start_mm + self.arc_length_mm


def arc_points(curvature_per_mm: float, u_mm) -> np.ndarray:
    """(n, 2) points (x, y) of an arc of curvature k starting at the origin along +x, at arc
    lengths ``u_mm`` (n,): ``(sin(k u) / k, (1 - cos(k u)) / k)``, exact at k = 0 too."""
    u = np.asarray(u_mm, dtype=np.float64)
    half = 0.5 * curvature_per_mm * u
    x = u * np.sinc(curvature_per_mm * u / np.pi)            # sin(k u) / k
    y = u * np.sin(half) * np.sinc(half / np.pi)             # 2 sin^2(k u / 2) / k
    return np.stack((x, y), axis=-1)


class ConstantCurvatureArmature:
    """Pure pose computation: a curvature -> (B, 3) bone positions and (B, 4) quaternions."""

    def __init__(self, config: ArcConfig) -> None:
        self.config = config
        s = np.asarray(config.bone_rest_s_mm, dtype=np.float64)
        rigid = np.asarray(config.bone_rigid, dtype=bool)
        self.roles = tuple("fixed" if r and si <= config.arc_start_mm + 1e-9 else "tip" if r else "segment"
                           for si, r in zip(s, rigid))
        roles = np.asarray(self.roles)
        self._fixed = roles == "fixed"
        # arc length on the chamber at which each moving bone is placed, and the straight offset past it
        self._u = np.clip(s - config.arc_start_mm, 0.0, config.arc_length_mm)
        self._u[self._fixed] = 0.0
        self._offset = np.where(roles == "tip", s - config.arc_end_mm, 0.0)
        self._rest = np.stack((s, np.zeros_like(s), np.zeros_like(s)), axis=1)
        self.max_curvature_per_mm = 2.0 * math.pi / config.arc_length_mm
        """Above this the arc closes on itself (more than a full turn): refused, never wrapped."""

    def pose(self, curvature_per_mm: float) -> tuple[np.ndarray, np.ndarray]:
        k = float(curvature_per_mm)
        if not math.isfinite(k) or abs(k) > self.max_curvature_per_mm:
            raise ConstantCurvatureError(f"curvature {k} /mm is not finite or bends the chamber more than "
                                         f"a full turn (|k| <= {self.max_curvature_per_mm:.4g} /mm)")
        theta = k * self._u
        xy = arc_points(k, self._u)
        pos = self._rest.copy()
        moving = ~self._fixed
        pos[moving, 0] = self.config.arc_start_mm + xy[moving, 0] + self._offset[moving] * np.cos(theta[moving])
        pos[moving, 1] = xy[moving, 1] + self._offset[moving] * np.sin(theta[moving])
        quat = np.zeros((pos.shape[0], 4))
        quat[:, 2] = np.sin(0.5 * theta)
        quat[:, 3] = np.cos(0.5 * theta)
        return pos, quat

    @property
    def parameter_names(self) -> list[str]:
        return [f"{n}.{f}" for n in self.config.bone_names for f in POSE_FIELDS] + [CURVATURE_PARAMETER]

    def packed(self, curvature_per_mm: float, pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
        return np.concatenate((np.concatenate((pos, quat), axis=1).ravel(), [float(curvature_per_mm)]))


def curvature_of(message: dict) -> float | None:
    """The curvature (1/mm) a Curvature message asks for: OK -> its curvature (1 / radius_mm if
    only the radius is set), STRAIGHT -> 0, NO_FIT / DEGENERATE -> None. Malformed -> ValueError."""
    status = int(message["status"])
    if status == STATUS_STRAIGHT:
        return 0.0
    if status in (STATUS_NO_FIT, STATUS_DEGENERATE):
        return None
    if status != STATUS_OK:
        raise ValueError(f"unknown Curvature status {status}")
    k = float(message["curvature_per_mm"])
    radius = float(message["radius_mm"])
    if k == 0.0 and radius > 0.0:
        k = 1.0 / radius
    if not math.isfinite(k):
        raise ValueError("curvature is not finite")
    return k


class ArcCore:
    """Curvature -> ArmaturePose, the stage core; every output keeps the input's stamp."""

    outputs = ("armature",)

    def __init__(self, config: ArcConfig) -> None:
        self.config = config
        self.armature = ConstantCurvatureArmature(config)
        self._names = self.armature.parameter_names
        self._free = np.asarray([len(self._names) - 1], dtype=np.uint32)
        self._parents = list(config.parents)
        self._bones = list(config.bone_names)
        self.outcome_counts = {"ok": 0, "straight": 0, "no_fit": 0, "degenerate": 0, "rejected": 0}

    @classmethod
    def from_profile(cls, profile) -> "ArcCore":
        return cls(ArcConfig.from_profile(profile))

    def step(self, message: dict) -> dict | None:
        try:
            k = curvature_of(message)
            status = int(message["status"])
            stamp = message["header"]["stamp"]
        except (KeyError, TypeError, ValueError):
            self.outcome_counts["rejected"] += 1
            return None
        if k is None:
            self.outcome_counts["no_fit" if status == STATUS_NO_FIT else "degenerate"] += 1
            return None
        try:
            pos, quat = self.armature.pose(k)
        except ConstantCurvatureError:
            self.outcome_counts["rejected"] += 1
            return None
        self.outcome_counts["straight" if status == STATUS_STRAIGHT else "ok"] += 1
        return {"header": {"stamp": stamp, "frame_id": self.config.frame_id}, "bone_names": self._bones,
                "parent_indices": self._parents, "relative_to_parent": False, "positions_mm": pos.ravel(),
                "orientations_xyzw": quat.ravel(), "parameter_names": self._names,
                "parameters": self.armature.packed(k, pos, quat), "free_parameter_indices": self._free}
