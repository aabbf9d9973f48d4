"""The rig: a triangle mesh, its skin weights (at most 4 influences per vertex) and the bones' bind
pose, in the robot base frame (mm; see ``softtwin.profiles.profile`` for the axes)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from softtwin.errors import SofttwinError

MAX_INFLUENCES = 4


class RigError(SofttwinError, ValueError):
    """A rig whose arrays do not fit together."""


@dataclass(frozen=True, eq=False)
class Rig:
    """A skinned mesh.

    * ``rest_positions_mm`` (N, 3) float32: vertices in the bind pose, base frame, mm;
    * ``triangles`` (T, 3) uint32: counter-clockwise seen from outside;
    * ``joints`` (N, 4) uint16: indices into ``bone_names``, one per influence (0 where unused);
    * ``weights`` (N, 4) float32: influence weights, >= 0, summing to 1 per vertex, largest first;
    * ``inverse_bind`` (B, 4, 4) float64: per bone the inverse of its bind transform (bone -> base,
      mm), so ``pose @ inverse_bind`` moves a rest vertex with the bone;
    * ``bone_names``, ``parents`` (-1 for a root), as in the robot profile.
    """

    name: str
    bone_names: tuple[str, ...]
    parents: tuple[int, ...]
    rest_positions_mm: np.ndarray
    triangles: np.ndarray
    joints: np.ndarray
    weights: np.ndarray
    inverse_bind: np.ndarray

    def __post_init__(self) -> None:
        b = len(self.bone_names)
        if b == 0:
            raise RigError("a rig needs at least one bone")
        if len(self.parents) != b or any(not (-1 <= p < b) or p == i for i, p in enumerate(self.parents)):
            raise RigError("parents need one index per bone, -1 for a root, none its own parent")
        n = self.rest_positions_mm.shape[0]
        if self.rest_positions_mm.shape != (n, 3):
            raise RigError(f"rest_positions_mm must be (N, 3), got {self.rest_positions_mm.shape}")
        if self.triangles.ndim != 2 or self.triangles.shape[1] != 3:
            raise RigError(f"triangles must be (T, 3), got {self.triangles.shape}")
        if self.triangles.size and int(self.triangles.max()) >= n:
            raise RigError("a triangle refers to a vertex that does not exist")
        if self.joints.shape != (n, MAX_INFLUENCES) or self.weights.shape != (n, MAX_INFLUENCES):
            raise RigError(f"joints and weights must be (N, {MAX_INFLUENCES})")
        if n and int(self.joints.max()) >= b:
            raise RigError("a joint index refers to a bone that does not exist")
        if (self.weights < 0).any() or not np.allclose(self.weights.sum(axis=1), 1.0, atol=1e-4):
            raise RigError("weights must be >= 0 and sum to 1 per vertex")
        if self.inverse_bind.shape != (b, 4, 4):
            raise RigError(f"inverse_bind must be ({b}, 4, 4), got {self.inverse_bind.shape}")

    @property
    def n_vertices(self) -> int:
        return int(self.rest_positions_mm.shape[0])

    @property
    def n_bones(self) -> int:
        return len(self.bone_names)

    @property
    def max_influences(self) -> int:
        """The largest number of non-zero weights on any vertex."""
        return int((self.weights > 0).sum(axis=1).max()) if self.n_vertices else 0

    @property
    def bind_matrices(self) -> np.ndarray:
        """(B, 4, 4) bind transforms (bone -> base frame, mm), the inverses of ``inverse_bind``."""
        return np.linalg.inv(self.inverse_bind)


def normalize_influences(joints: np.ndarray, weights: np.ndarray, max_influences: int = MAX_INFLUENCES):
    """Keep the ``max_influences`` largest weights per vertex (largest first), renormalise them to
    sum to 1 and pad to 4 columns: ``(joints uint16 (N, 4), weights float32 (N, 4))``.
    Rows whose weights are all zero are an error."""
    if not 1 <= max_influences <= MAX_INFLUENCES:
        raise RigError(f"max_influences must be 1..{MAX_INFLUENCES}")
    j = np.asarray(joints)
    w = np.asarray(weights, dtype=np.float64)
    order = np.argsort(-w, axis=1, kind="stable")[:, :max_influences]
    w = np.take_along_axis(w, order, axis=1)
    j = np.take_along_axis(j, order, axis=1)
    w = np.where(w > 0.0, w, 0.0)
    total = w.sum(axis=1, keepdims=True)
    if (total <= 0).any():
        raise RigError(f"{int((total <= 0).sum())} vertices have no influence")
    w = w / total
    j = np.where(w > 0.0, j, 0)
    out_j = np.zeros((j.shape[0], MAX_INFLUENCES), dtype=np.uint16)
    out_w = np.zeros((w.shape[0], MAX_INFLUENCES), dtype=np.float32)
    out_j[:, :max_influences] = j
    out_w[:, :max_influences] = w
    # float32 rounding: put the residual on the largest weight so rows sum to 1 in float32 too
    out_w[:, 0] += (1.0 - out_w.sum(axis=1, dtype=np.float64)).astype(np.float32)
    return out_j, out_w
