"""The single-chamber finger's procedural mesh and weights, skinned with the constant-curvature
armature: closed and outward, weights summing to 1, the neutral axis on the arc."""

import math

import numpy as np
import pytest

from softtwin.profiles import load_profile
from softtwin.rigs import mesh_rig
from softtwin.shape.constant_curvature import ArcConfig, ArcCore, ConstantCurvatureArmature, arc_points
from softtwin.skin import LinearBlendSkinning, RigError
from softtwin.skin.flex_mesh import flex_mesh, flex_rig
from softtwin.skin.gltf import vertex_normals
from softtwin.skin.mesh import signed_volume
from softtwin.skin.stage import SkinConfig, SkinCore

PROFILE = load_profile("flex-finger")
ACT = PROFILE.actuator
SEGMENT_MM = 10.0        # the profile's segment bone spacing D


@pytest.fixture(scope="module")
def rig():
    return flex_rig(PROFILE, 10_000)


@pytest.mark.parametrize("n", [500, 10_000, 40_000])
def test_vertex_count_within_a_few_percent(n):
    v, t = flex_mesh(ACT, n)
    assert abs(v.shape[0] - n) / n < 0.03 and v.dtype == np.float32 and t.dtype == np.uint32


def test_too_few_vertices_refused():
    with pytest.raises(RigError, match="at least 100"):
        flex_mesh(ACT, 50)


def test_closed_consistently_oriented_and_outward(rig):
    t = rig.triangles.astype(np.int64)
    edges = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert (counts == 2).all()                              # watertight: every edge in two triangles
    directed = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    assert np.unique(directed, axis=0).shape[0] == directed.shape[0]   # each way once: consistent
    vol = signed_volume(rig.rest_positions_mm, rig.triangles)
    box = ACT.length_mm * ACT.width_mm * ACT.height_mm
    assert 0.85 * box < vol < box                           # a rounded box, only the tip tapers
    # vertex normals point away from the section's centre line (x, -h/2, 0) on the tube
    v = rig.rest_positions_mm.astype(np.float64)
    n = vertex_normals(rig.rest_positions_mm, rig.triangles)
    tube = slice(0, v.shape[0] - 2)
    centre = np.stack((v[tube, 0], np.full(v.shape[0] - 2, -ACT.height_mm / 2), np.zeros(v.shape[0] - 2)), 1)
    side = (v[tube] - centre)[:, 1:]
    assert (np.einsum("ij,ij->i", n[tube, 1:], side) > 0).mean() > 0.99
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5)


def test_geometry_follows_the_frame_convention(rig):
    v = rig.rest_positions_mm
    np.testing.assert_allclose(v.min(axis=0), [0.0, -ACT.height_mm, -ACT.width_mm / 2], atol=1e-4)
    np.testing.assert_allclose(v.max(axis=0), [ACT.length_mm, 0.0, ACT.width_mm / 2], atol=1e-4)
    axis = neutral_axis(rig)
    x = v[axis, 0]
    assert x.min() == 0.0 and x.max() == pytest.approx(ACT.length_mm) and axis.sum() > 50


def test_weights_sum_to_one_two_influences_bones_own_their_parts(rig):
    w, j = rig.weights.astype(np.float64), rig.joints
    assert np.allclose(w.sum(axis=1), 1.0, atol=1e-6) and (w >= 0).all() and rig.max_influences == 2
    x = rig.rest_positions_mm[:, 0]
    names = PROFILE.bone_names
    base, tip = x < ACT.arc_start_mm, x > ACT.arc_end_mm
    assert (j[base, 0] == names.index("base")).all() and np.allclose(w[base, 0], 1.0)
    assert (j[tip, 0] == names.index("tip")).all() and np.allclose(w[tip, 0], 1.0)
    # half way between two segment heads: half each
    mid = np.abs(x - 45.0) < 1e-3
    if mid.any():
        assert np.allclose(np.sort(w[mid, :2], axis=1), 0.5, atol=1e-3)


def neutral_axis(rig):
    v = rig.rest_positions_mm
    return (np.abs(v[:, 1]) < 1e-6) & (np.abs(v[:, 2]) < 1e-6)


def expected_axis(k, x):
    """Where a point of the neutral axis at rest x lies on the bent finger (closed form)."""
    u = np.clip(x - ACT.arc_start_mm, 0.0, ACT.chamber_length_mm)
    xy = arc_points(k, u)
    out = np.stack((ACT.arc_start_mm + xy[:, 0], xy[:, 1]), 1)
    past = np.maximum(x - ACT.arc_end_mm, 0.0)
    theta = k * ACT.chamber_length_mm
    out += past[:, None] * np.array([math.cos(theta), math.sin(theta)])
    before = x < ACT.arc_start_mm
    out[before] = np.stack((x[before], np.zeros(before.sum())), 1)
    return out


@pytest.mark.parametrize("k", [0.0, 0.005, 0.015, 0.03, -0.01])
def test_skinned_neutral_axis_lies_on_the_arc(rig, k):
    """Tolerance: linear blending of the two tangent frames that bracket a point is at most
    k D^2 / 8 off the circle (flex_mesh's docstring; 0.375 mm at k = 0.03, D = 10 mm), plus
    float32 rounding of the vertices (< 1e-4 mm at 120 mm)."""
    pos, quat = ConstantCurvatureArmature(ArcConfig.from_profile(PROFILE)).pose(k)
    out = LinearBlendSkinning(rig).deform_pose(pos, quat)
    axis = neutral_axis(rig)
    x = rig.rest_positions_mm[axis, 0].astype(np.float64)
    err = np.hypot(*(out[axis, :2] - expected_axis(k, x)).T)
    bound = abs(k) * SEGMENT_MM ** 2 / 8 + 1e-3
    assert err.max() <= bound, (err.max(), bound)
    assert np.allclose(out[axis, 2], 0.0, atol=1e-4)       # the bend stays in its plane
    # and the error has the predicted shape: k D^2 w (1 - w) / 2 at fraction w between two heads
    # (0 at each head, the bound half way); higher-order terms are ~(k D)^2 of it (9 % at k = 0.03)
    w = np.clip((x - ACT.arc_start_mm) / SEGMENT_MM, 0.0, None)
    w = np.where(x >= ACT.arc_end_mm, 0.0, w - np.floor(w))
    predicted = abs(k) * SEGMENT_MM ** 2 * w * (1.0 - w) / 2.0
    assert np.abs(err - predicted).max() <= 0.1 * (bound - 1e-3) + 1e-4


def test_rigid_parts_move_rigidly(rig):
    pos, quat = ConstantCurvatureArmature(ArcConfig.from_profile(PROFILE)).pose(0.03)
    out = LinearBlendSkinning(rig).deform_pose(pos, quat).astype(np.float64)
    rest = rig.rest_positions_mm.astype(np.float64)
    base = rest[:, 0] < ACT.arc_start_mm
    assert np.allclose(out[base], rest[base], atol=1e-4)
    tip = np.flatnonzero(rest[:, 0] > ACT.arc_end_mm)
    d_rest = np.linalg.norm(rest[tip[:, None]] - rest[tip[None, ::7]], axis=2)
    d_out = np.linalg.norm(out[tip[:, None]] - out[tip[None, ::7]], axis=2)
    assert np.allclose(d_rest, d_out, atol=1e-3)


def test_skin_stage_core_uses_the_finger_rig():
    arc = ArcCore.from_profile(PROFILE)
    skin = SkinCore(PROFILE, SkinConfig(5_000, 30.0), mesh_rig(PROFILE, 5_000))
    assert skin.rig.name == "flex-finger-procedural" and skin.mesh_id.startswith("flex-finger-")
    msg = {"header": {"stamp": {"sec": 5, "nanosec": 0}, "frame_id": "camera"}, "status": 0,
           "curvature_per_mm": 0.02, "radius_mm": 50.0}
    mesh = skin.step(arc.step(msg))
    verts = mesh["positions_mm"].reshape(-1, 3)
    assert mesh["vertex_count"] == skin.rig.n_vertices and verts[:, 1].max() > 40.0   # bent toward +y
    topo = skin.topology_message({"stamp": {"sec": 5, "nanosec": 0}, "frame_id": "base"})
    assert topo["triangle_indices"].size == skin.rig.triangles.size


def test_profile_rig_dispatches_on_the_kind():
    assert mesh_rig(PROFILE, 1_000).name == "flex-finger-procedural"
    assert mesh_rig(load_profile("bellows-finger"), 1_000).name == "bellows-finger-procedural"
