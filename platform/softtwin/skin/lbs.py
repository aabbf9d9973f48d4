"""Linear blend skinning, precomputed so that a frame is one dense matrix product.

For vertex ``v`` with rest position ``r`` (homogeneous ``[r, 1]``), influences ``(j_k, w_k)`` and
bone matrices ``M_b = pose_b @ inverse_bind_b`` (4 x 4)::

    v' = sum_k w_k * M_{j_k}[:3, :] @ [r, 1]
       = sum_b sum_i A[v, 4 b + i] * M_b[:3, i]       with A[v, 4 b + i] = (sum_{k: j_k = b} w_k) * [r, 1]_i

so with ``A`` (N, 4B) computed once from the rig and ``G`` (4B, 3), ``G[4 b + i] = M_b[:3, i]``,
built from the B bone poses each frame, the deformed mesh is ``A @ G``: one float32 GEMM whose cost
does not depend on the number of influences per vertex (only on N and B).

``LinearBlendSkinning.deform_gather`` is the textbook per-influence loop (gather the bone matrix of
every influence, multiply, accumulate), kept as a reference and for the benchmark.
"""

from __future__ import annotations

import numpy as np

from softtwin.shape.armature import pose_matrices
from softtwin.skin.rig import MAX_INFLUENCES, Rig


class LinearBlendSkinning:
    """The skin stage's pure core: bone poses -> deformed vertices (N, 3) float32, mm."""

    def __init__(self, rig: Rig, dtype=np.float32) -> None:
        self.rig = rig
        self.dtype = np.dtype(dtype)
        n, b = rig.n_vertices, rig.n_bones
        rest_h = np.ones((n, 4), dtype=np.float64)
        rest_h[:, :3] = rig.rest_positions_mm
        # per vertex and bone the summed weight (a joint can appear twice in a malformed rig)
        wb = np.zeros((n, b), dtype=np.float64)
        rows = np.repeat(np.arange(n), MAX_INFLUENCES)
        np.add.at(wb, (rows, rig.joints.astype(np.intp).ravel()), rig.weights.astype(np.float64).ravel())
        self._a = (wb[:, :, None] * rest_h[:, None, :]).reshape(n, 4 * b).astype(self.dtype)
        self._inverse_bind = np.asarray(rig.inverse_bind, dtype=np.float64)
        self._g = np.empty((4 * b, 3), dtype=self.dtype)
        self._rest_h = rest_h.astype(self.dtype)
        self._joints = rig.joints.astype(np.intp)
        self._weights = rig.weights.astype(self.dtype)

    @property
    def n_vertices(self) -> int:
        return self.rig.n_vertices

    def bone_matrix_stack(self, pose) -> np.ndarray:
        """``G`` (4B, 3) of bone poses ``pose`` (B, 4, 4), bone -> base frame, mm."""
        m = np.matmul(np.asarray(pose, dtype=np.float64), self._inverse_bind)     # (B, 4, 4)
        g = self._g
        g[:] = m[:, :3, :].transpose(0, 2, 1).reshape(-1, 3)
        return g

    def deform(self, pose, out: np.ndarray | None = None) -> np.ndarray:
        """Deformed vertices (N, 3) for bone poses ``pose`` (B, 4, 4); ``out`` reuses a buffer."""
        g = self.bone_matrix_stack(pose)
        if out is None:
            return self._a @ g
        return np.matmul(self._a, g, out=out)

    def deform_pose(self, positions_mm, quaternions_xyzw, out: np.ndarray | None = None) -> np.ndarray:
        """Deformed vertices for bone origins (B, 3) and quaternions (B, 4) (x, y, z, w), as a
        ``ShapeResult`` gives them."""
        return self.deform(pose_matrices(positions_mm, quaternions_xyzw), out=out)

    def deform_gather(self, pose, influences: int = MAX_INFLUENCES) -> np.ndarray:
        """Reference: the per-influence loop over the first ``influences`` columns."""
        m = np.matmul(np.asarray(pose, dtype=np.float64), self._inverse_bind)[:, :3, :].astype(self.dtype)
        out = np.zeros((self.n_vertices, 3), dtype=self.dtype)
        for k in range(influences):
            mk = m[self._joints[:, k]]                                   # (N, 3, 4)
            out += self._weights[:, k, None] * np.einsum("nij,nj->ni", mk, self._rest_h)
        return out


SkinCore = LinearBlendSkinning
