"""A procedural mesh of the single-chamber finger (``flex-finger``), rigged to the profile's bones.

Geometry (base frame, mm; see ``softtwin.profiles.profile``): the finger lies along +x from the
base (``x = 0``) to the tip (``x = actuator.length_mm``). Its strain-limiting layer, the neutral
axis that keeps its length when the chamber inflates, is the top face ``y = 0``; the body hangs
below it toward -y (``height_mm`` deep, ``width_mm`` wide in z, centred on ``z = 0``), so the
finger bends toward +y.

* cross-sections are rounded rectangles (superellipses) with one vertex on the top centre line
  (``y = 0, z = 0``: the neutral axis itself is part of the mesh);
* the rigid base and the chamber are full size; the rigid tip rounds off (a quarter ellipse in
  depth and width) to ``TIP_FRACTION`` of the section, closed by a fan cap like the base;
* a closed, consistently oriented triangle mesh (tube plus two fan caps), counter-clockwise seen
  from outside, ``rings * around + 2`` vertices within ~1 % of the requested count.

Weights follow the rest arc length x (``flex_weights``): the base bone owns the base, the tip bone
the tip, and along the chamber each vertex blends the two segment bones whose heads bracket it
linearly (hat functions; the chamber's end is the tip bone's head). With bone heads on the arc and
each bone's x axis along its tangent, a neutral-axis vertex at distance ``d`` past a head of
spacing ``D`` is the blend of two tangent-line extrapolations, each ``k d^2 / 2`` (resp.
``k (D - d)^2 / 2``) off the arc, so it lies within ``k D^2 / 8`` of the arc (at ``d = D / 2``):
0.375 mm for ``flex-finger`` (D = 10 mm) at its maximum curvature 0.03 /mm.
"""

from __future__ import annotations

import math

import numpy as np

from softtwin.skin.mesh import signed_volume
from softtwin.skin.rig import Rig, RigError, normalize_influences

SUPERELLIPSE = 6.0       # cross-section exponent: 2 an ellipse, large a sharp rectangle
TIP_FRACTION = 0.35      # the rounded tip ends at this fraction of the full section


def _ring_scale(chamber, x: np.ndarray) -> np.ndarray:
    """Relative section size along x: 1 over base and chamber, a quarter ellipse down to
    ``TIP_FRACTION`` over the tip."""
    tip = chamber.tip_length_mm
    if tip <= 0:
        return np.ones_like(x)
    t = np.clip((x - chamber.arc_end_mm) / tip, 0.0, 1.0)
    return TIP_FRACTION + (1.0 - TIP_FRACTION) * np.sqrt(1.0 - t * t)


def _grid_size(chamber, vertices: int) -> tuple[int, int]:
    perimeter = 2.0 * (chamber.width_mm + chamber.height_mm)
    # a multiple of 4 puts a ring vertex on the top centre line (the neutral axis)
    around = max(8, 4 * int(round(math.sqrt(vertices * perimeter / chamber.length_mm) / 4)))
    rings = max(4, int(round((vertices - 2) / around)))
    return rings, around


def _ring_x(chamber, rings: int) -> np.ndarray:
    """Ring positions along x: uniform over base and chamber, denser over the rounded tip (evenly
    spaced along the tip's silhouette) so the dome stays smooth; the chamber's ends are rings."""
    length = chamber.length_mm
    if chamber.tip_length_mm <= 0:
        return np.linspace(0.0, length, rings)
    fine = np.linspace(0.0, length, 20_000)
    depth = _ring_scale(chamber, fine) * chamber.height_mm
    s = np.concatenate(([0.0], np.cumsum(np.hypot(np.diff(fine), np.diff(depth)))))
    x = np.interp(np.linspace(0.0, s[-1], rings), s, fine)
    for mark in (chamber.arc_start_mm, chamber.arc_end_mm):   # snap the nearest inner ring onto each boundary
        if 0.0 < mark < length:
            x[1 + int(np.argmin(np.abs(x[1:-1] - mark)))] = mark
    return np.maximum.accumulate(x)


def flex_mesh(chamber, vertices: int = 20_000) -> tuple[np.ndarray, np.ndarray]:
    """Rest vertices (N, 3) float32 (mm) and triangles (T, 3) uint32 of the finger's body."""
    if vertices < 100:
        raise RigError("a finger mesh needs at least 100 vertices")
    rings, around = _grid_size(chamber, vertices)
    rx = _ring_x(chamber, rings)
    scale = _ring_scale(chamber, rx)
    phi = 2.0 * np.pi * np.arange(around) / around
    e = 2.0 / SUPERELLIPSE
    cy = np.sign(np.sin(phi)) * np.abs(np.sin(phi)) ** e
    cz = np.sign(np.cos(phi)) * np.abs(np.cos(phi)) ** e
    cz[around // 4] = 0.0                                   # exactly on the neutral axis (cos(pi/2) != 0 in floats)
    half_y = 0.5 * chamber.height_mm * scale
    half_z = 0.5 * chamber.width_mm * scale
    pos = np.empty((rings, around, 3), dtype=np.float64)
    pos[:, :, 0] = rx[:, None]
    pos[:, :, 1] = -half_y[:, None] + half_y[:, None] * cy[None, :]     # the top stays on y = 0
    pos[:, :, 2] = half_z[:, None] * cz[None, :]
    caps = np.array([[rx[0], -half_y[0], 0.0], [rx[-1], -half_y[-1], 0.0]])
    verts = np.concatenate((pos.reshape(-1, 3), caps)).astype(np.float32)
    i = np.arange(rings - 1)[:, None]
    j = np.arange(around)[None, :]
    a = i * around + j
    b = i * around + (j + 1) % around
    c = (i + 1) * around + (j + 1) % around
    d = (i + 1) * around + j
    tube = np.concatenate((np.stack((a, b, c), -1).reshape(-1, 3), np.stack((a, c, d), -1).reshape(-1, 3)))
    c0, c1 = rings * around, rings * around + 1
    jj = np.arange(around)
    last = (rings - 1) * around
    cap0 = np.stack((np.full(around, c0), (jj + 1) % around, jj), axis=1)
    cap1 = np.stack((np.full(around, c1), last + jj, last + (jj + 1) % around), axis=1)
    tris = np.concatenate((tube, cap0, cap1)).astype(np.uint32)
    if signed_volume(verts, tris) < 0:
        tris = tris[:, ::-1].copy()
    return verts, tris


def flex_weights(x_mm, bones, chamber, max_influences: int = 4):
    """Skin weights of positions ``x_mm`` (N,) along the finger (see the module docstring):
    ``(joints (N, 4) uint16, weights (N, 4) float32)``, two influences at most."""
    x = np.asarray(x_mm, dtype=np.float64)
    start, end = chamber.arc_start_mm, chamber.arc_end_mm
    segs = [i for i, b in enumerate(bones) if not b.rigid]
    base = [i for i, b in enumerate(bones) if b.rigid and b.rest_s_mm <= start + 1e-9]
    tips = [i for i, b in enumerate(bones) if b.rigid and b.rest_s_mm >= end - 1e-9]
    if not segs:
        raise RigError("a finger rig needs at least one segment bone")
    # hat functions over the heads of the segment bones, closed at the chamber's end by the first tip bone
    heads = [bones[i].rest_s_mm for i in segs]
    owners = list(segs)
    if tips:
        first_tip = min(tips, key=lambda i: bones[i].rest_s_mm)
        heads.append(end)
        owners.append(first_tip)
    weights = np.zeros((x.shape[0], len(bones)))
    inside = (x >= start) & (x <= end)
    xi = x[inside]
    for k, owner in enumerate(owners):
        onehot = np.zeros(len(owners))
        onehot[k] = 1.0
        weights[inside, owner] += np.interp(xi, heads, onehot)
    # no rigid bone at an end: the nearest segment bone carries it
    for group, region in ((base or segs[:1], x < start), (tips or segs[-1:], x > end)):
        if not region.any():
            continue
        s = np.array([bones[i].rest_s_mm for i in group])
        # each vertex follows the last rigid bone whose head it has passed (the first one before all)
        pick = np.clip(np.searchsorted(s, x[region], side="right") - 1, 0, len(group) - 1)
        rows = np.flatnonzero(region)
        weights[rows, np.asarray(group)[pick]] = 1.0
    joints = np.broadcast_to(np.arange(len(bones)), weights.shape)
    return normalize_influences(joints, weights, max_influences)


def flex_rig(profile, vertices: int | None = None, max_influences: int = 4) -> Rig:
    """The procedural rig of a single-chamber profile: mesh, weights and the bind pose (each bone at
    ``(rest_s_mm, 0, 0)``, identity: the constant-curvature armature at zero curvature)."""
    chamber = profile.actuator
    n = int(vertices if vertices is not None else profile.mesh.vertices)
    verts, tris = flex_mesh(chamber, n)
    joints, weights = flex_weights(verts[:, 0], profile.bones, chamber, max_influences)
    inv_bind = np.tile(np.eye(4), (len(profile.bones), 1, 1))
    inv_bind[:, 0, 3] = [-bone.rest_s_mm for bone in profile.bones]
    return Rig(name=f"{profile.name}-procedural", bone_names=tuple(profile.bone_names),
               parents=tuple(profile.parent_indices), rest_positions_mm=verts, triangles=tris,
               joints=joints, weights=weights, inverse_bind=inv_bind)
