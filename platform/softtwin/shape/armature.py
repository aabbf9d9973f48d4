"""Bone placement on the marker spline (the paper's method) and the pose parameter vectors.

Frames and units (see ``softtwin.profiles.profile``): everything is in the robot base frame,
right-handed, x along the actuator at rest, y toward the bending side, z = x cross y; mm and rad.
Quaternions are unit quaternions in the order **(x, y, z, w)**, rotating bone coordinates into the
base frame.

Bone placement
--------------
The spline's arc length ``u`` starts at marker 0; marker 0 sits at ``profile.markers.rest_s_mm[0]``
along the actuator, so a bone at rest arc length ``s`` is sampled at ``u = s - rest_s_mm[0]``.

* **fixed** bones: rigid bones at or before marker 0 (the rigid base). Their pose never changes:
  origin ``(s, 0, 0)`` (the base bone at the origin), identity orientation.
* **sampled** bones (every other bone that is not a tip bone): origin = the spline point at
  ``u``; orientation from the unit tangent ``t`` there. The tangent rotated by +90 degrees about
  the bending axis, ``n = (-t_y, t_x)``, is the bone's y axis (its "up", the direction it bends
  toward), ``t`` its x axis, and the bone's rotation is the angle that turns the rest direction
  into them: ``theta = atan2(t_y, t_x)``, a rotation about +z,
  ``q = (0, 0, sin(theta / 2), cos(theta / 2))``. At rest the tangent is +x, theta = 0 and the
  orientation is the identity. In 3D the orientation is the shortest-arc rotation taking +x onto
  ``t`` (no twist about the tangent), which is the same rotation for a planar tangent.
* **tip** bones: rigid bones at or beyond the last marker. They follow the last spline tangent
  ``t_end``: orientation from ``t_end``, origin ``p_end + (s - rest_s_mm[-1]) * t_end`` (rigidly
  attached to the last marker). Beyond the ends a sampled bone continues straight along the end
  tangent as well.

Planar angles are unwrapped along the chain, so a finger that curls past 180 degrees keeps
continuous angles (and quaternions with w < 0 past 180 degrees).

Pose vectors
------------
The full (packed) pose vector is bone-major, 7 values per bone in profile order, followed by the
free parameters::

    [<bone>.x_mm, <bone>.y_mm, <bone>.z_mm, <bone>.qx, <bone>.qy, <bone>.qz, <bone>.qw] * B,
    then the free block

so ``packed[7 * b + j]`` is value ``j`` of bone ``b`` (for ``bellows-finger``: ``base.x_mm`` is
index 0, ``bellow_1.x_mm`` index 7, ``bellow_1.qw`` index 13, ..., ``tip.qw`` index 48).

The free parameters are the ones that really vary: one per non-fixed bone (every bellow bone and
the rigid tip, whose orientation follows the last tangent and so changes too), in profile order:

* planar profile (``markers.dims == 2``): ``<bone>.rz_rad``, the absolute angle theta of the bone
  in the base frame (not relative to its parent: the joint angle is the difference with the
  parent's), for ``bellows-finger``: ``bellow_1.rz_rad .. bellow_5.rz_rad, tip.rz_rad`` at
  packed indices 49..54;
* 3D profile (``dims == 3``): ``<bone>.ry_rad, <bone>.rz_rad``, the y and z components of the
  bone's rotation vector (the swing from +x onto the tangent has no x component); for a planar
  bend ry = 0 and rz = theta.

``PoseLayout.free_indices`` gives their indices in the packed vector; they duplicate information
in the quaternions (``theta = 2 atan2(qz, qw)``), which is what the end-to-end network learns.

``ArmatureSolver.pose_from_free`` is the inverse used after the end-to-end network: forward kinematics
of the chain from marker 0's rest position with each pair of consecutive bones joined by a
constant-curvature arc of their rest arc-length distance (chord ``du * sinc(dtheta / 2)`` along the
mean direction). It is exact for a piecewise constant-curvature actuator and within ~0.1 mm of the
spline positions at 0.45 rad per bellow.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from softtwin.errors import SofttwinError
from softtwin.shape.spline import _ONES, END_CONDITIONS, ArcLengthSpline, fit_spline

POSE_FIELDS = ("x_mm", "y_mm", "z_mm", "qx", "qy", "qz", "qw")
IDENTITY_XYZW = (0.0, 0.0, 0.0, 1.0)


class ShapeConfigError(SofttwinError, ValueError):
    """A profile whose bones cannot be placed on the marker spline."""


@dataclass(frozen=True)
class ShapeConfig:
    """What the shape stage needs from a robot profile (``ShapeConfig.from_profile``)."""

    bone_names: tuple[str, ...]
    parents: tuple[int, ...]
    bone_rest_s_mm: tuple[float, ...]
    bone_rigid: tuple[bool, ...]
    marker_rest_s_mm: tuple[float, ...]
    planar: bool = True
    end_condition: str = "not-a-knot"
    refinements: int = 1
    sample_count: int = 32

    def __post_init__(self) -> None:
        b = len(self.bone_names)
        if not (len(self.parents) == len(self.bone_rest_s_mm) == len(self.bone_rigid) == b) or b == 0:
            raise ShapeConfigError("bone_names, parents, bone_rest_s_mm and bone_rigid need one entry per bone")
        if len(self.marker_rest_s_mm) < 2:
            raise ShapeConfigError("at least 2 markers are needed for a spline")
        if self.end_condition not in END_CONDITIONS:
            raise ShapeConfigError(f"end_condition must be one of {END_CONDITIONS}")
        if self.refinements < 0 or self.sample_count < 0:
            raise ShapeConfigError("refinements and sample_count must be >= 0")
        s0 = self.marker_rest_s_mm[0]
        for name, s, rigid in zip(self.bone_names, self.bone_rest_s_mm, self.bone_rigid):
            if not rigid and s < s0 - 1e-9:
                raise ShapeConfigError(f"bone {name} is not rigid but lies before marker 0 "
                                       f"({s} < {s0} mm): it cannot be placed on the spline")

    @classmethod
    def from_profile(cls, profile, **overrides) -> "ShapeConfig":
        cfg = cls(bone_names=tuple(b.name for b in profile.bones),
                  parents=tuple(b.parent for b in profile.bones),
                  bone_rest_s_mm=tuple(float(b.rest_s_mm) for b in profile.bones),
                  bone_rigid=tuple(bool(b.rigid) for b in profile.bones),
                  marker_rest_s_mm=tuple(float(s) for s in profile.markers.rest_s_mm),
                  planar=profile.markers.dims == 2)
        return replace(cfg, **overrides) if overrides else cfg

    def bone_roles(self) -> tuple[str, ...]:
        """Per bone ``"fixed"``, ``"sampled"`` or ``"tip"`` (see the module docstring)."""
        s0, s_last = self.marker_rest_s_mm[0], self.marker_rest_s_mm[-1]
        roles = []
        for s, rigid in zip(self.bone_rest_s_mm, self.bone_rigid):
            if rigid and s <= s0 + 1e-9:
                roles.append("fixed")
            elif rigid and s >= s_last - 1e-9:
                roles.append("tip")
            else:
                roles.append("sampled")
        return tuple(roles)


@dataclass(frozen=True)
class PoseLayout:
    """Names and indices of the packed pose vector and of the free-parameter vector."""

    bone_names: tuple[str, ...]
    free_bones: tuple[int, ...]            # bone index of each free bone, profile order
    planar: bool

    @property
    def n_bones(self) -> int:
        return len(self.bone_names)

    @property
    def n_pose(self) -> int:
        return 7 * self.n_bones

    @property
    def free_per_bone(self) -> int:
        return 1 if self.planar else 2

    @property
    def free_names(self) -> tuple[str, ...]:
        axes = ("rz_rad",) if self.planar else ("ry_rad", "rz_rad")
        return tuple(f"{self.bone_names[b]}.{a}" for b in self.free_bones for a in axes)

    @property
    def parameter_names(self) -> tuple[str, ...]:
        return tuple(f"{n}.{f}" for n in self.bone_names for f in POSE_FIELDS) + self.free_names

    @property
    def n_parameters(self) -> int:
        return self.n_pose + len(self.free_names)

    @property
    def free_indices(self) -> np.ndarray:
        return np.arange(self.n_pose, self.n_parameters, dtype=np.uint32)

    def index(self, name: str) -> int:
        """Index of one parameter (``"bellow_1.x_mm"``) in the packed vector."""
        try:
            return self.parameter_names.index(name)
        except ValueError:
            raise KeyError(f"no pose parameter {name!r}") from None

    def pack(self, positions_mm, quaternions_xyzw, free=None) -> np.ndarray:
        """The packed vector from (B, 3) positions and (B, 4) quaternions; the free block is
        computed from the quaternions unless given."""
        pos = np.asarray(positions_mm, dtype=np.float64).reshape(self.n_bones, 3)
        quat = np.asarray(quaternions_xyzw, dtype=np.float64).reshape(self.n_bones, 4)
        if free is None:
            free = free_from_quaternions(quat[list(self.free_bones)], self.planar)
        out = np.empty(self.n_parameters)
        out[:self.n_pose] = np.concatenate((pos, quat), axis=1).ravel()
        out[self.n_pose:] = np.asarray(free, dtype=np.float64).ravel()
        return out

    def unpack(self, packed) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(positions (B, 3), quaternions (B, 4), free (F,))`` from a packed vector."""
        v = np.asarray(packed, dtype=np.float64).ravel()
        if v.shape[0] != self.n_parameters:
            raise ValueError(f"a packed pose has {self.n_parameters} values, got {v.shape[0]}")
        pose = v[:self.n_pose].reshape(self.n_bones, 7)
        return pose[:, :3].copy(), pose[:, 3:].copy(), v[self.n_pose:].copy()


@dataclass(eq=False, slots=True)
class ShapeResult:
    """One solved frame. Arrays are float64, mm, in the base frame; ``bone_positions_mm`` and
    ``bone_quaternions_xyzw`` are views into ``packed`` (use ``np.ascontiguousarray`` for raw
    buffers)."""

    spline: ArcLengthSpline
    sample_s_mm: np.ndarray              # (S,) arc lengths of the samples, uniform over [0, L]
    sample_points_mm: np.ndarray         # (S, dims)
    sample_tangents: np.ndarray          # (S, dims) unit tangents
    bone_positions_mm: np.ndarray        # (B, 3) bone origins
    bone_quaternions_xyzw: np.ndarray    # (B, 4)
    packed: np.ndarray                   # (P,) full pose, layout.parameter_names
    layout: PoseLayout = field(repr=False)

    @property
    def dims(self) -> int:
        return self.spline.dims

    @property
    def knot_s_mm(self) -> np.ndarray:
        """Arc length of each marker along the spline (marker 0 at 0)."""
        return self.spline.knots

    @property
    def length_mm(self) -> float:
        return self.spline.length_mm

    @property
    def free(self) -> np.ndarray:
        return self.packed[self.layout.n_pose:]

    @property
    def packed_names(self) -> tuple[str, ...]:
        return self.layout.parameter_names

    @property
    def free_names(self) -> tuple[str, ...]:
        return self.layout.free_names

    @property
    def free_indices(self) -> np.ndarray:
        return self.layout.free_indices


def planar_quaternions(theta) -> np.ndarray:
    """(n, 4) quaternions (x, y, z, w) of rotations by ``theta`` (n,) about +z."""
    half = 0.5 * np.asarray(theta, dtype=np.float64)
    q = np.zeros(half.shape + (4,))
    q[..., 2] = np.sin(half)
    q[..., 3] = np.cos(half)
    return q


def swing_quaternions(tangents) -> np.ndarray:
    """(n, 4) shortest-arc quaternions (x, y, z, w) taking +x onto the unit ``tangents`` (n, 3).
    A tangent pointing back along -x gives the half turn about +z (the planar limit)."""
    t = np.asarray(tangents, dtype=np.float64)
    q = np.empty(t.shape[:-1] + (4,))
    q[..., 0] = 0.0
    q[..., 1] = -t[..., 2]
    q[..., 2] = t[..., 1]
    q[..., 3] = 1.0 + t[..., 0]
    norm = np.sqrt((q * q).sum(axis=-1))
    back = norm < 1e-9
    if back.any():
        q[back] = (0.0, 0.0, 1.0, 0.0)
        norm[back] = 1.0
    return q / norm[..., None]


def free_from_quaternions(quaternions_xyzw, planar: bool) -> np.ndarray:
    """The free parameters of (F, 4) bone quaternions: planar ``theta = 2 atan2(qz, qw)``
    (unwrapped along the chain), else the (ry, rz) rotation-vector components, flattened."""
    q = np.asarray(quaternions_xyzw, dtype=np.float64).reshape(-1, 4)
    if planar:
        theta = 2.0 * np.arctan2(q[:, 2], q[:, 3])
        return np.unwrap(theta) if theta.shape[0] > 1 else theta
    w = q[:, 3]
    sign = np.where(w < 0.0, -1.0, 1.0)
    v = q[:, :3] * sign[:, None]
    s = np.sqrt((v * v).sum(axis=1))
    angle = 2.0 * np.arctan2(s, np.abs(w))
    scale = np.where(s > 1e-12, angle / np.maximum(s, 1e-300), 2.0)
    return (v[:, 1:] * scale[:, None]).ravel()


def quaternions_from_free(free, planar: bool) -> np.ndarray:
    """(F, 4) quaternions of the free parameters (the inverse of ``free_from_quaternions``)."""
    f = np.asarray(free, dtype=np.float64)
    if planar:
        return planar_quaternions(f.ravel())
    rv = f.reshape(-1, 2)
    angle = np.sqrt((rv * rv).sum(axis=1))
    q = np.zeros((rv.shape[0], 4))
    k = np.where(angle > 1e-12, np.sin(0.5 * angle) / np.maximum(angle, 1e-300), 0.5)
    q[:, 1:3] = rv * k[:, None]
    q[:, 3] = np.cos(0.5 * angle)
    return q


def quaternion_x_axis(quaternions_xyzw) -> np.ndarray:
    """The rotated +x axis (n, 3) of unit quaternions (n, 4): a bone's tangent."""
    q = np.asarray(quaternions_xyzw, dtype=np.float64).reshape(-1, 4)
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack((1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + z * w), 2.0 * (x * z - y * w)), axis=1)


def quaternion_matrices(quaternions_xyzw) -> np.ndarray:
    """(n, 3, 3) rotation matrices of unit quaternions (n, 4) in (x, y, z, w) order."""
    q = np.asarray(quaternions_xyzw, dtype=np.float64).reshape(-1, 4)
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    r = np.empty((q.shape[0], 3, 3))
    r[:, 0, 0] = 1.0 - 2.0 * (y * y + z * z)
    r[:, 0, 1] = 2.0 * (x * y - z * w)
    r[:, 0, 2] = 2.0 * (x * z + y * w)
    r[:, 1, 0] = 2.0 * (x * y + z * w)
    r[:, 1, 1] = 1.0 - 2.0 * (x * x + z * z)
    r[:, 1, 2] = 2.0 * (y * z - x * w)
    r[:, 2, 0] = 2.0 * (x * z - y * w)
    r[:, 2, 1] = 2.0 * (y * z + x * w)
    r[:, 2, 2] = 1.0 - 2.0 * (x * x + y * y)
    return r


def pose_matrices(positions_mm, quaternions_xyzw) -> np.ndarray:
    """(B, 4, 4) homogeneous bone-to-base transforms from positions (B, 3) and quaternions (B, 4)."""
    pos = np.asarray(positions_mm, dtype=np.float64).reshape(-1, 3)
    m = np.zeros((pos.shape[0], 4, 4))
    m[:, :3, :3] = quaternion_matrices(quaternions_xyzw)
    m[:, :3, 3] = pos
    m[:, 3, 3] = 1.0
    return m


def matrix_quaternions(rotations) -> np.ndarray:
    """(n, 4) unit quaternions (x, y, z, w), w >= 0, of rotation matrices (n, 3, 3)."""
    r = np.asarray(rotations, dtype=np.float64).reshape(-1, 3, 3)
    out = np.empty((r.shape[0], 4))
    for i, m in enumerate(r):
        tr = m[0, 0] + m[1, 1] + m[2, 2]
        if tr > 0.0:
            s = math.sqrt(tr + 1.0) * 2.0
            q = ((m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s)
        elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
            s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2.0
            q = (0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s)
        elif m[1, 1] > m[2, 2]:
            s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2.0
            q = ((m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s)
        else:
            s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2.0
            q = ((m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s)
        qa = np.array(q)
        out[i] = qa / np.linalg.norm(qa) * (1.0 if qa[3] >= 0.0 else -1.0)
    return out


class ArmatureSolver:
    """The array-level shape algorithm: markers -> spline samples, bone poses, packed and free vectors.

    ``ArmatureSolver(profile)`` or ``ArmatureSolver(config=ShapeConfig(...))``."""

    def __init__(self, profile=None, *, config: ShapeConfig | None = None, **overrides) -> None:
        if config is None:
            if profile is None:
                raise TypeError("ArmatureSolver needs a profile or a config")
            config = ShapeConfig.from_profile(profile, **overrides)
        elif overrides:
            config = replace(config, **overrides)
        self.config = config
        roles = config.bone_roles()
        self.roles = roles
        b = len(roles)
        s0, s_last = config.marker_rest_s_mm[0], config.marker_rest_s_mm[-1]
        rest_s = np.asarray(config.bone_rest_s_mm, dtype=np.float64)
        free_bones = tuple(i for i, r in enumerate(roles) if r != "fixed")
        self.layout = PoseLayout(bone_names=config.bone_names, free_bones=free_bones, planar=config.planar)
        self._free = np.asarray(free_bones, dtype=np.intp)
        nf = len(free_bones)
        # a contiguous run of free bones is written through a slice (cheaper than fancy indexing)
        self._free_rows = (slice(free_bones[0], free_bones[-1] + 1)
                           if nf and free_bones == tuple(range(free_bones[0], free_bones[-1] + 1)) else self._free)
        is_tip = np.array([roles[i] == "tip" for i in free_bones], dtype=bool)
        self._is_tip = is_tip
        self._any_tip = bool(is_tip.any())
        # queries: per free bone its u (a tip bone: the end of the spline, u = L), then the samples
        self._u_free = np.where(is_tip, 0.0, rest_s[self._free] - s0) if nf else np.zeros(0)
        self._tip_len = is_tip.astype(np.float64)
        self._tip_offset = np.where(is_tip, rest_s[self._free] - s_last, 0.0) if nf else np.zeros(0)
        self._sample_frac = np.linspace(0.0, 1.0, config.sample_count) if config.sample_count else np.zeros(0)
        self._nf = nf
        self._n_pose = self.layout.n_pose
        self._any_tip_offset = bool(np.any(self._tip_offset != 0.0))
        self._u_max = float(self._u_free.max()) if nf else 0.0
        # rest pose: fixed bones keep it
        template = np.zeros((b, 7))
        template[:, 0] = rest_s
        template[:, 6] = 1.0
        self._template = np.concatenate((template.ravel(), np.zeros(len(self.layout.free_names))))
        self.rest_positions_mm = template[:, :3].copy()
        self.rest_quaternions_xyzw = template[:, 3:].copy()
        # forward kinematics of the free chain (arc-length order = profile order is not assumed)
        u_chain = np.where(is_tip, s_last - s0, rest_s[self._free] - s0) if nf else np.zeros(0)
        order = np.argsort(u_chain, kind="stable")
        self._fk_order = order
        self._fk_du = np.diff(np.concatenate(([0.0], u_chain[order]))) if nf else np.zeros(0)
        self._fk_anchor = np.array([s0, 0.0, 0.0])

    # -- the stage -------------------------------------------------------------------------------
    def solve(self, markers_mm) -> ShapeResult:
        """Markers (M, 2|3) in mm, ordered base to tip, in the base frame -> one ShapeResult."""
        cfg = self.config
        markers = np.asarray(markers_mm, dtype=np.float64)
        if markers.ndim != 2 or markers.shape[0] != len(cfg.marker_rest_s_mm):
            raise ValueError(f"expected ({len(cfg.marker_rest_s_mm)}, 2|3) markers, got shape {markers.shape}")
        spline = fit_spline(markers, cfg.end_condition, cfg.refinements)
        dims = markers.shape[1]
        length = spline.knots[-1]
        nf = self._nf
        q = np.concatenate((self._u_free + self._tip_len * length, self._sample_frac * length))
        if length >= self._u_max:
            pos, der = spline._evaluate_inside(q)
            extra = None
        else:               # a bone beyond the end of a short spline: continue straight
            pos, der, extra = spline._evaluate(q)
        if dims == 2:
            tan = der / np.hypot(der[:, 0], der[:, 1])[:, None]
        else:
            tan = der / np.sqrt((der * der).dot(_ONES[dims]))[:, None]
        if extra is not None:
            pos += extra[:, None] * tan
        packed = self._template.copy()
        n_pose = self._n_pose
        pose = packed[:n_pose].reshape(-1, 7)
        if nf:
            bt = tan[:nf]
            bp = pos[:nf]
            if self._any_tip_offset:
                bp = bp + self._tip_offset[:, None] * bt
            rows = self._free_rows
            pose[rows, :dims] = bp
            if dims == 2:
                theta = np.arctan2(bt[:, 1], bt[:, 0])
                th = theta.tolist()
                if max(th) - min(th) > math.pi:
                    theta = np.unwrap(theta)
                half = 0.5 * theta
                pose[rows, 5] = np.sin(half)
                pose[rows, 6] = np.cos(half)
                if cfg.planar:
                    packed[n_pose:] = theta
                else:
                    packed[n_pose + 1::2] = theta
            else:
                quat = swing_quaternions(bt)
                pose[rows, 3:] = quat
                packed[n_pose:] = free_from_quaternions(quat, cfg.planar)
        return ShapeResult(spline, q[nf:], pos[nf:], tan[nf:], pose[:, :3], pose[:, 3:], packed, self.layout)

    # -- the inverse used by the end-to-end network --------------------------------------------
    def pose_from_free(self, free) -> tuple[np.ndarray, np.ndarray]:
        """Bone positions (B, 3) and quaternions (B, 4) from a free-parameter vector: forward
        kinematics of the chain (see the module docstring)."""
        f = np.asarray(free, dtype=np.float64).ravel()
        if f.shape[0] != len(self.layout.free_names):
            raise ValueError(f"a free vector has {len(self.layout.free_names)} values, got {f.shape[0]}")
        positions = self.rest_positions_mm.copy()
        quats = self.rest_quaternions_xyzw.copy()
        nf = self._nf
        if not nf:
            return positions, quats
        fq = quaternions_from_free(f, self.config.planar)
        order = self._fk_order
        du = self._fk_du
        if self.config.planar:
            theta = f[order]
            prev = np.concatenate((theta[:1], theta[:-1]))
            mid = 0.5 * (theta + prev)
            chord = du * np.sinc((theta - prev) / (2.0 * np.pi))
            steps = np.stack((chord * np.cos(mid), chord * np.sin(mid), np.zeros(nf)), axis=1)
            tangents = np.stack((np.cos(theta), np.sin(theta), np.zeros(nf)), axis=1)
        else:
            tangents = quaternion_x_axis(fq[order])
            prev = np.concatenate((tangents[:1], tangents[:-1]))
            cross = np.cross(prev, tangents)
            phi = np.arctan2(np.sqrt((cross * cross).sum(axis=1)), (prev * tangents).sum(axis=1))
            small = phi < 1e-6
            factor = np.where(small, 0.5 + phi * phi / 24.0, np.tan(0.5 * phi) / np.where(small, 1.0, phi))
            steps = (du * factor)[:, None] * (prev + tangents)
        arc = self._fk_anchor + np.cumsum(steps, axis=0)
        arc += (self._tip_offset[order])[:, None] * tangents
        bones = self._free[order]
        positions[bones] = arc
        quats[self._free] = fq
        return positions, quats

    def free_from_pose(self, quaternions_xyzw) -> np.ndarray:
        """The free vector of (B, 4) bone quaternions."""
        q = np.asarray(quaternions_xyzw, dtype=np.float64).reshape(-1, 4)
        return free_from_quaternions(q[self._free], self.config.planar)
