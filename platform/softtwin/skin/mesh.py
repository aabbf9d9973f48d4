"""A procedural mesh of the bellows actuator, rigged to the profile's bones.

Geometry (base frame, mm; see ``softtwin.profiles.profile``): the actuator lies along +x from
``x = 0`` (the base) to ``x = actuator.length_mm`` (the tip). Its flat inextensible layer is the top
face ``y = 0``, where the markers and the bone origins are; the body hangs below it, toward -y
(the chambers inflate away from the layer, so the actuator bends toward +y); it is
``actuator.width_mm`` wide in z, centred on ``z = 0``.

* rigid base box ``0 <= x <= base_length_mm`` and rigid tip box at the end, full height;
* ``bellows`` chambers of ``bellow_pitch_mm``: each chamber is full height, separated from its
  neighbours by a gap (the bellow wall) where only a thin layer under the inextensible layer
  remains: a corrugated profile;
* cross-sections are rounded rectangles (superellipses); the rings are spaced evenly along the
  side silhouette, so the steep chamber walls get as many rings as the flat parts;
* a closed, consistently oriented triangle mesh (tube plus two fan caps), counter-clockwise seen
  from outside; ``rings * around + 2`` vertices, within ~1 % of the requested count.

Weights are a gradient ramp along x (the rest arc length): each bone owns its own section
(``[rest_s_mm, rest_s_mm + length_mm)``, the base bone the rigid base, the tip bone the tip), and
across every boundary between two bellows the weight blends linearly over ``ramp_mm`` centred on
the wall; at a boundary with a rigid part the whole ramp lies on the bellow side, so the rigid
boxes move rigidly with their bone. At most ``max_influences`` (<= 4) influences per vertex,
weights summing to 1.
"""

from __future__ import annotations

import math

import numpy as np

from softtwin.skin.rig import Rig, RigError, normalize_influences

NECK_FRACTION = 0.35        # depth of the layer left in a bellow wall gap, as a fraction of the height
GAP_FRACTION = 0.12         # half-width of a gap, as a fraction of the pitch (each side of a boundary)
WALL_FRACTION = 0.05        # width of a chamber wall's rounding, as a fraction of the pitch
SUPERELLIPSE = 6.0          # cross-section exponent: 2 an ellipse, large a sharp rectangle


def _smoothstep(t):
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _silhouette(actuator, n_fine: int = 20_000) -> tuple[np.ndarray, np.ndarray]:
    """The depth profile along the actuator: x (mm) and the relative depth r(x) in (0, 1]; the
    jumps between the rigid boxes and the first and last wall are vertical steps."""
    base, pitch, nb = actuator.base_length_mm, actuator.bellow_pitch_mm, actuator.bellows
    end_bellows = base + nb * pitch
    length = actuator.length_mm
    xs = [np.array([0.0, base])]
    rs = [np.array([1.0, 1.0])]
    xb = np.linspace(base, end_bellows, max(n_fine, 50 * nb))
    xi = ((xb - base) / pitch)
    frac = xi - np.floor(xi)
    frac[-1] = 1.0
    d = np.minimum(frac, 1.0 - frac)                  # distance to the nearest boundary, in pitches
    r = NECK_FRACTION + (1.0 - NECK_FRACTION) * _smoothstep((d - GAP_FRACTION) / WALL_FRACTION)
    xs.append(xb)
    rs.append(r)
    xs.append(np.array([end_bellows, length]))
    rs.append(np.array([1.0, 1.0]))
    return np.concatenate(xs), np.concatenate(rs)


def _rings(actuator, n_rings: int) -> tuple[np.ndarray, np.ndarray]:
    """X and relative depth of ``n_rings`` rings spaced evenly along the side silhouette."""
    x, r = _silhouette(actuator)
    y = r * actuator.height_mm
    seg = np.hypot(np.diff(x), np.diff(y))
    s = np.concatenate(([0.0], np.cumsum(seg)))
    targets = np.linspace(0.0, s[-1], n_rings)
    # interpolate along the polyline (vertical steps have equal x and two depths)
    idx = np.clip(np.searchsorted(s, targets, side="right") - 1, 0, len(seg) - 1)
    t = np.where(seg[idx] > 0, (targets - s[idx]) / np.where(seg[idx] > 0, seg[idx], 1.0), 0.0)
    return x[idx] + t * (x[idx + 1] - x[idx]), r[idx] + t * (r[idx + 1] - r[idx])


def _grid_size(actuator, vertices: int) -> tuple[int, int]:
    x, r = _silhouette(actuator, 2000)
    sil = float(np.hypot(np.diff(x), np.diff(r * actuator.height_mm)).sum())
    perimeter = 2.0 * (actuator.width_mm + actuator.height_mm * (1 + NECK_FRACTION) / 2)
    # a multiple of 4 puts a ring vertex on the top line (the inextensible layer, y = 0)
    around = max(8, 4 * int(round(math.sqrt(vertices * perimeter / sil) / 4)))
    rings = max(4, int(round((vertices - 2) / around)))
    return rings, around


def bellows_mesh(actuator, vertices: int = 100_000) -> tuple[np.ndarray, np.ndarray]:
    """Rest vertices (N, 3) float32 (mm) and triangles (T, 3) uint32 of the bellows body."""
    if vertices < 100:
        raise RigError("a bellows mesh needs at least 100 vertices")
    rings, around = _grid_size(actuator, vertices)
    rx, rr = _rings(actuator, rings)
    phi = 2.0 * np.pi * np.arange(around) / around
    e = 2.0 / SUPERELLIPSE
    cy = np.sign(np.sin(phi)) * np.abs(np.sin(phi)) ** e
    cz = np.sign(np.cos(phi)) * np.abs(np.cos(phi)) ** e
    half_y = 0.5 * actuator.height_mm * rr                  # (rings,)
    centre_y = -half_y                                      # the top stays on y = 0
    half_z = 0.5 * actuator.width_mm
    pos = np.empty((rings, around, 3), dtype=np.float64)
    pos[:, :, 0] = rx[:, None]
    pos[:, :, 1] = centre_y[:, None] + half_y[:, None] * cy[None, :]
    pos[:, :, 2] = half_z * cz[None, :]
    pos = pos.reshape(-1, 3)
    caps = np.array([[rx[0], centre_y[0], 0.0], [rx[-1], centre_y[-1], 0.0]])
    verts = np.concatenate((pos, caps)).astype(np.float32)
    # tube quads (i, j) -> (i, j+1), (i+1, j+1), (i+1, j)
    i = np.arange(rings - 1)[:, None]
    j = np.arange(around)[None, :]
    a = i * around + j
    b = i * around + (j + 1) % around
    c = (i + 1) * around + (j + 1) % around
    d = (i + 1) * around + j
    tube = np.concatenate((np.stack((a, b, c), -1).reshape(-1, 3), np.stack((a, c, d), -1).reshape(-1, 3)))
    c0, c1 = rings * around, rings * around + 1
    jj = np.arange(around)
    cap0 = np.stack((np.full(around, c0), (jj + 1) % around, jj), axis=1)
    last = (rings - 1) * around
    cap1 = np.stack((np.full(around, c1), last + jj, last + (jj + 1) % around), axis=1)
    tris = np.concatenate((tube, cap0, cap1)).astype(np.uint32)
    if signed_volume(verts, tris) < 0:
        tris = tris[:, ::-1].copy()
    return verts, tris


def signed_volume(vertices, triangles) -> float:
    """Signed volume of a closed triangle mesh (positive: counter-clockwise seen from outside)."""
    v = np.asarray(vertices, dtype=np.float64)
    t = np.asarray(triangles, dtype=np.intp)
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def ramp_weights(x_mm, bones, ramp_mm: float, max_influences: int = 4):
    """Gradient-ramp weights (see the module docstring) of positions along the actuator ``x_mm``
    (N,) for the profile's ``bones``: ``(joints (N, 4) uint16, weights (N, 4) float32)``."""
    x = np.asarray(x_mm, dtype=np.float64)
    order = sorted(range(len(bones)), key=lambda i: bones[i].rest_s_mm)
    # blend t_k across the boundary k between order[k] and order[k+1]: 0 left of it, 1 right of it
    ts = []
    for left, right in zip(order[:-1], order[1:]):
        c = bones[right].rest_s_mm
        if bones[left].rigid and not bones[right].rigid:
            lo, hi = c, c + ramp_mm
        elif bones[right].rigid and not bones[left].rigid:
            lo, hi = c - ramp_mm, c
        elif bones[left].rigid and bones[right].rigid:
            lo, hi = c, c
        else:
            lo, hi = c - 0.5 * ramp_mm, c + 0.5 * ramp_mm
        if hi > lo:
            ts.append(np.clip((x - lo) / (hi - lo), 0.0, 1.0))
        else:
            ts.append((x >= c).astype(np.float64))
    # w(order[k]) = t_{k-1} - t_k with t_{-1} = 1 and t_{B-1} = 0: sums to 1 (telescoping)
    t = np.stack([np.ones_like(x)] + ts + [np.zeros_like(x)], axis=1)
    w_sorted = np.clip(t[:, :-1] - t[:, 1:], 0.0, None)
    weights = np.zeros((x.shape[0], len(bones)))
    weights[:, order] = w_sorted
    joints = np.broadcast_to(np.arange(len(bones)), weights.shape)
    return normalize_influences(joints, weights, max_influences)


def bellows_rig(profile, vertices: int | None = None, ramp_mm: float | None = None,
                max_influences: int = 4) -> Rig:
    """The procedural rig of a bellows profile: mesh, ramp weights and the bones' bind pose (each
    bone at ``(rest_s_mm, 0, 0)`` with identity orientation, as ``ArmatureSolver`` puts them at rest).

    ``vertices`` defaults to ``profile.mesh.vertices``; ``ramp_mm`` to 40 % of the bellow pitch."""
    act = profile.actuator
    n = int(vertices if vertices is not None else profile.mesh.vertices)
    ramp = float(ramp_mm) if ramp_mm is not None else 0.4 * act.bellow_pitch_mm
    verts, tris = bellows_mesh(act, n)
    joints, weights = ramp_weights(verts[:, 0], profile.bones, ramp, max_influences)
    b = len(profile.bones)
    inv_bind = np.tile(np.eye(4), (b, 1, 1))
    inv_bind[:, 0, 3] = [-bone.rest_s_mm for bone in profile.bones]
    return Rig(name=f"{profile.name}-procedural", bone_names=tuple(profile.bone_names),
               parents=tuple(profile.parent_indices), rest_positions_mm=verts, triangles=tris,
               joints=joints, weights=weights, inverse_bind=inv_bind)
