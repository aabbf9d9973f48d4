"""Bone poses between the base frame and parent-relative frames (tf2's convention). Pure numpy.

Quaternions are (x, y, z, w) as everywhere in softtwin. A stage core may not import the gateway's
copy of these helpers (it sits above the stages), and tf needs only these few lines.
"""

from __future__ import annotations

import numpy as np

from softtwin.errors import SofttwinError


class HierarchyError(SofttwinError, ValueError):
    """Parent indices that do not form a forest over the bones."""


def multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise Hamilton product a * b of (N, 4) quaternions (b applied first)."""
    ax, ay, az, aw = a.T
    bx, by, bz, bw = b.T
    return np.stack((aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz), axis=1)


def conjugate(q: np.ndarray) -> np.ndarray:
    return q * np.array([-1.0, -1.0, -1.0, 1.0])


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product (np.cross costs tens of microseconds on a few rows)."""
    return np.stack((a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
                     a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                     a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]), axis=1)


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate (N, 3) vectors by (N, 4) unit quaternions."""
    u, w = q[:, :3], q[:, 3:4]
    t = 2.0 * _cross(u, v)
    return v + w * t + _cross(u, t)


def topological_order(parents: np.ndarray) -> np.ndarray:
    """Bone indices with every parent before its children; HierarchyError for cycles and bad indices."""
    n = parents.size
    if ((parents < -1) | (parents >= n) | (parents == np.arange(n))).any():
        raise HierarchyError("a parent index is out of range or a bone is its own parent")
    depth = np.full(n, -1, dtype=np.int64)
    for i in range(n):
        chain, j = [], i
        while j >= 0 and depth[j] < 0:
            if len(chain) > n:
                raise HierarchyError("the parent indices contain a cycle")
            chain.append(j)
            j = int(parents[j])
        d = -1 if j < 0 else int(depth[j])
        for k in reversed(chain):
            d += 1
            depth[k] = d
    return np.argsort(depth, kind="stable")


def to_parent_relative(p: np.ndarray, q: np.ndarray, parents: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Base-frame poses (N, 3), (N, 4) -> poses in the parent bone's frame (roots: in the base frame)."""
    has = parents >= 0
    idx = np.where(has, parents, 0)
    inv = conjugate(q[idx])
    local_p = np.where(has[:, None], rotate(inv, p - p[idx]), p)
    local_q = np.where(has[:, None], multiply(inv, q), q)
    return local_p, local_q


def to_base(local_p: np.ndarray, local_q: np.ndarray, parents: np.ndarray,
            order: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The inverse of `to_parent_relative`, walking the bones in `order` (`topological_order`)."""
    p, q = local_p.copy(), local_q.copy()
    for i in order:
        j = int(parents[i])
        if j >= 0:
            q[i] = multiply(q[j:j + 1], local_q[i:i + 1])[0]
            p[i] = p[j] + rotate(q[j:j + 1], local_p[i:i + 1])[0]
    return p, q
