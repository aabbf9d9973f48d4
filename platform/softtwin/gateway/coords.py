"""softtwin base frame -> Unity, and base-frame bone poses -> parent-relative (local) poses. Pure numpy.

softtwin's base frame is right-handed (x along the actuator at rest, y toward the bending side,
z = x cross y, millimetres). Unity is left-handed, Y up, metres. The axis map is ROS-TCP-Connector's
``M`` (rows: x_u = -y, y_u = z, z_u = x; det M = -1):

    position    (x, y, z)_mm        -> (-y, z, x) * 0.001 m
    quaternion  (qx, qy, qz, qw)    -> (-qy, qz, qx, -qw)      (the same rotation as (qy, -qz, -qx, qw))

For an improper axis map a rotation matrix becomes ``M R M^T`` and its axis, a pseudo-vector,
becomes ``det(M) * M axis``, hence the sign change of the vector part. ``M`` is a conjugation, so
parent-relative poses stay parent-relative: converting local poses equals making the converted
base-frame poses local (tested).
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from softtwin.errors import SofttwinError

MM_TO_M = 0.001
SOFTTWIN_TO_UNITY = np.array([[0.0, -1.0, 0.0],
                              [0.0, 0.0, 1.0],
                              [1.0, 0.0, 0.0]])


class PoseError(SofttwinError, ValueError):
    """A pose that cannot be sent: non-finite numbers, inconsistent sizes, a broken hierarchy."""


def positions_to_unity_m(positions_mm: np.ndarray) -> np.ndarray:
    """(N, 3) softtwin mm -> (N, 3) Unity metres."""
    p = np.asarray(positions_mm, dtype=np.float64).reshape(-1, 3)
    return p[:, (1, 2, 0)] * np.array([-MM_TO_M, MM_TO_M, MM_TO_M])


def quaternions_to_unity(quaternions_xyzw: np.ndarray) -> np.ndarray:
    """(N, 4) softtwin (x, y, z, w) -> (N, 4) Unity (x, y, z, w), w >= 0 (the same rotation)."""
    q = np.asarray(quaternions_xyzw, dtype=np.float64).reshape(-1, 4)
    out = q[:, (1, 2, 0, 3)] * np.array([1.0, -1.0, -1.0, 1.0])
    return np.where(out[:, 3:4] < 0.0, -out, out)


def quaternion_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b of (N, 4) (x, y, z, w) quaternions (b applied first)."""
    ax, ay, az, aw = np.asarray(a, dtype=np.float64).reshape(-1, 4).T
    bx, by, bz, bw = np.asarray(b, dtype=np.float64).reshape(-1, 4).T
    out = np.empty((max(ax.size, bx.size), 4))
    out[:, 0] = aw * bx + ax * bw + ay * bz - az * by
    out[:, 1] = aw * by - ax * bz + ay * bw + az * bx
    out[:, 2] = aw * bz + ax * by - ay * bx + az * bw
    out[:, 3] = aw * bw - ax * bx - ay * by - az * bz
    return out


def quaternion_conjugate(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64).reshape(-1, 4)
    return q * np.array([-1.0, -1.0, -1.0, 1.0])


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate (N, 3) vectors by (N, 4) unit quaternions (the standard formula, as Unity's q * v)."""
    q = np.asarray(q, dtype=np.float64).reshape(-1, 4)
    v = np.asarray(v, dtype=np.float64).reshape(-1, 3)
    u, w = q[:, :3], q[:, 3:4]
    t = 2.0 * _cross(u, v)
    return v + w * t + _cross(u, t)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product (np.cross costs about 10 us per call on small arrays)."""
    out = np.empty_like(a)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


def quaternion_matrix(q: np.ndarray) -> np.ndarray:
    """(4,) unit quaternion (x, y, z, w) -> 3x3 rotation matrix (the standard formula)."""
    x, y, z, w = np.asarray(q, dtype=np.float64)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def check_parents(parents, n: int) -> np.ndarray:
    """The parent indices as an int array, if they form a forest over n bones (roots are -1)."""
    p = np.asarray(parents, dtype=np.int64).reshape(-1)
    if p.size != n:
        raise PoseError(f"{p.size} parent indices for {n} bones")
    if ((p < -1) | (p >= n) | (p == np.arange(n))).any():
        raise PoseError("a parent index is out of range or a bone is its own parent")
    reaches_root = np.zeros(n, dtype=bool)
    for i in range(n):  # every chain must reach a root (no cycle); each bone is walked once: O(n)
        chain, j = [], i
        while j >= 0 and not reaches_root[j]:
            if len(chain) > n:
                raise PoseError("the parent indices contain a cycle")
            chain.append(j)
            j = int(p[j])
        reaches_root[chain] = True
    return p


def to_parent_relative(positions: np.ndarray, quaternions_xyzw: np.ndarray, parents) -> tuple[np.ndarray, np.ndarray]:
    """Base-frame poses -> each bone's pose in its parent's frame (roots stay relative to the base).

    local_q = conj(q_parent) * q, local_p = rotate(conj(q_parent), p - p_parent); any length unit."""
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    q = np.asarray(quaternions_xyzw, dtype=np.float64).reshape(-1, 4)
    par = np.asarray(parents, dtype=np.int64)
    has = par >= 0
    idx = np.where(has, par, 0)
    inv_parent = quaternion_conjugate(q[idx])
    local_p = np.where(has[:, None], rotate(inv_parent, p - p[idx]), p)
    local_q = np.where(has[:, None], quaternion_multiply(inv_parent, q), q)
    return local_p, local_q


def from_parent_relative(local_p: np.ndarray, local_q: np.ndarray, parents) -> tuple[np.ndarray, np.ndarray]:
    """The inverse of `to_parent_relative` (forward kinematics over the hierarchy)."""
    lp = np.asarray(local_p, dtype=np.float64).reshape(-1, 3)
    lq = np.asarray(local_q, dtype=np.float64).reshape(-1, 4)
    par = check_parents(parents, lp.shape[0])
    p, q = np.empty_like(lp), np.empty_like(lq)
    done = np.zeros(lp.shape[0], dtype=bool)

    def solve(i: int) -> None:
        chain = []
        j = i
        while j >= 0 and not done[j]:
            chain.append(j)
            j = int(par[j])
        for k in reversed(chain):
            parent = int(par[k])
            if parent < 0:
                p[k], q[k] = lp[k], lq[k]
            else:
                q[k] = quaternion_multiply(q[parent], lq[k])[0]
                p[k] = p[parent] + rotate(q[parent], lp[k])[0]
            done[k] = True

    for i in range(lp.shape[0]):
        solve(i)
    return p, q


def unity_local_poses(positions_mm: np.ndarray, quaternions_xyzw: np.ndarray, parents,
                      relative_to_parent: bool) -> tuple[np.ndarray, np.ndarray]:
    """What the gateway sends, as (N, 3) positions and (N, 4) quaternions: see `unity_local_values`."""
    v = np.array(unity_local_values(positions_mm, quaternions_xyzw, parents, relative_to_parent)).reshape(-1, 7)
    return v[:, :3], v[:, 3:]


def unity_local_values(positions_mm, quaternions_xyzw, parents, relative_to_parent: bool) -> list[float]:
    """Local poses in Unity coordinates, metres, flat (px, py, pz, qx, qy, qz, qw per bone); validated first.

    Refuses non-finite values, sizes that disagree with the parents, quaternions far from unit length
    (others are normalised), and broken hierarchies. The arithmetic is plain Python floats: for a
    handful of bones that is 5x cheaper than numpy's per-call overhead (37 vs 230 us for 7 bones
    here); `to_parent_relative` and the axis functions above are the numpy reference (tested equal).
    Flat floats go straight into the JSON template: no array between conversion and encoding."""
    return unity_local_flat(_floats(positions_mm), _floats(quaternions_xyzw), _parents_tuple(parents),
                            relative_to_parent)


def unity_local_flat(p, q, parents: tuple[int, ...], relative_to_parent: bool) -> list[float]:
    """`unity_local_values` of flat float sequences and a checked parents tuple (`_parents_tuple`)."""
    par = _checked_parents_tuple(parents)
    n = len(par)
    if n == 0:
        raise PoseError("no bones")
    if len(p) != 3 * n or len(q) != 4 * n:
        raise PoseError(f"{len(p)} position and {len(q)} orientation values for {n} bones "
                        f"(need {3 * n} and {4 * n})")
    if not (all(map(math.isfinite, p)) and all(map(math.isfinite, q))):
        raise PoseError("non-finite number (NaN or inf) in the pose")
    return _local_unity(p, q, par, relative_to_parent)


def _floats(values) -> list[float]:
    """Any array-like as a flat list of Python floats (the decoder's 1-D float64 arrays directly)."""
    if isinstance(values, np.ndarray) and values.ndim == 1 and values.dtype == np.float64:
        return values.tolist()
    return np.asarray(values, dtype=np.float64).reshape(-1).tolist()


def _parents_tuple(parents) -> tuple[int, ...]:
    """The parents as a checked tuple of ints (`check_parents` once per distinct hierarchy)."""
    if isinstance(parents, tuple):
        key = parents
    else:
        key = tuple(np.asarray(parents).reshape(-1).tolist())
    return _checked_parents_tuple(key)


@lru_cache(maxsize=64)
def _checked_parents_tuple(parents: tuple) -> tuple[int, ...]:
    """`check_parents` once per hierarchy (the stream repeats the same one every message)."""
    return tuple(check_parents(parents, len(parents)).tolist())


def _units(q: list[float], n: int) -> list[tuple[float, float, float, float]]:
    out = []
    for i in range(n):
        x, y, z, w = q[4 * i:4 * i + 4]
        norm = math.sqrt(x * x + y * y + z * z + w * w)
        if abs(norm - 1.0) > 1e-3:
            raise PoseError(f"orientation of bone {i} is not a unit quaternion (norm {norm:.4g})")
        out.append((x / norm, y / norm, z / norm, w / norm))
    return out


def _local_unity(p: list[float], q: list[float], parents: tuple[int, ...], relative: bool) -> list[float]:
    units = _units(q, len(parents))
    out: list[float] = []
    for i, parent in enumerate(parents):
        px, py, pz = p[3 * i:3 * i + 3]
        x, y, z, w = units[i]
        if parent >= 0 and not relative:
            ax, ay, az, aw = units[parent]
            ax, ay, az = -ax, -ay, -az  # conj(q_parent)
            vx, vy, vz = px - p[3 * parent], py - p[3 * parent + 1], pz - p[3 * parent + 2]
            tx, ty, tz = 2.0 * (ay * vz - az * vy), 2.0 * (az * vx - ax * vz), 2.0 * (ax * vy - ay * vx)
            px = vx + aw * tx + (ay * tz - az * ty)
            py = vy + aw * ty + (az * tx - ax * tz)
            pz = vz + aw * tz + (ax * ty - ay * tx)
            x, y, z, w = (aw * x + ax * w + ay * z - az * y, aw * y - ax * z + ay * w + az * x,
                          aw * z + ax * y - ay * x + az * w, aw * w - ax * x - ay * y - az * z)
        if w >= 0.0:
            out += (-py * MM_TO_M, pz * MM_TO_M, px * MM_TO_M, y, -z, -x, w)
        else:
            out += (-py * MM_TO_M, pz * MM_TO_M, px * MM_TO_M, -y, z, x, -w)
    return out
