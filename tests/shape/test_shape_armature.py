"""Bone placement, packing and the free-vector kinematics against hand-computed cases."""

import numpy as np
import pytest

from softtwin.profiles import load_profile
from softtwin.shape import ArmatureSolver, PoseLayout, ShapeConfig, ShapeConfigError, pose_matrices
from softtwin.shape.armature import (
    free_from_quaternions,
    matrix_quaternions,
    quaternion_matrices,
    quaternion_x_axis,
    quaternions_from_free,
)


@pytest.fixture(scope="module")
def profile():
    return load_profile("bellows-finger")


@pytest.fixture(scope="module")
def core(profile):
    return ArmatureSolver(profile)


def marker_s(profile):
    return np.array(profile.markers.rest_s_mm) - profile.markers.rest_s_mm[0]


def circle(profile, radius, s=None):
    s = marker_s(profile) if s is None else s
    x0 = profile.markers.rest_s_mm[0]
    return np.c_[x0 + radius * np.sin(s / radius), radius * (1.0 - np.cos(s / radius))]


def test_roles_and_layout(core, profile):
    assert core.roles == ("fixed", "sampled", "sampled", "sampled", "sampled", "sampled", "tip")
    lay = core.layout
    names = lay.parameter_names
    assert len(names) == 7 * 7 + 6 == lay.n_parameters
    assert names[:7] == ("base.x_mm", "base.y_mm", "base.z_mm", "base.qx", "base.qy", "base.qz", "base.qw")
    assert lay.index("bellow_1.x_mm") == 7 and lay.index("bellow_1.qw") == 13 and lay.index("tip.qw") == 48
    assert lay.free_names == ("bellow_1.rz_rad", "bellow_2.rz_rad", "bellow_3.rz_rad", "bellow_4.rz_rad",
                              "bellow_5.rz_rad", "tip.rz_rad")
    assert lay.free_indices.tolist() == list(range(49, 55))
    assert [names[i] for i in lay.free_indices] == list(lay.free_names)


def test_straight_actuator_gives_identity_at_rest_arc_lengths(core, profile):
    markers = np.c_[np.array(profile.markers.rest_s_mm), np.zeros(6)]
    r = core.solve(markers)
    rest = np.array([[b.rest_s_mm, 0.0, 0.0] for b in profile.bones])
    np.testing.assert_allclose(r.bone_positions_mm, rest, atol=1e-9)
    np.testing.assert_allclose(r.bone_quaternions_xyzw, np.tile([0, 0, 0, 1.0], (7, 1)), atol=1e-12)
    np.testing.assert_allclose(r.free, 0.0, atol=1e-12)
    np.testing.assert_allclose(r.knot_s_mm, marker_s(profile), atol=1e-9)
    assert r.length_mm == pytest.approx(85.0)
    assert r.sample_points_mm.shape == (32, 2) and r.sample_s_mm[-1] == pytest.approx(85.0)


@pytest.mark.parametrize("radius", [40.0, 60.0, 100.0, 400.0])
def test_constant_curvature_arc_gives_the_exact_bone_angles(core, profile, radius):
    r = core.solve(circle(profile, radius))
    s_bones = np.array([b.rest_s_mm for b in profile.bones[1:]]) - profile.markers.rest_s_mm[0]
    exact = s_bones / radius
    # the spline's end-tangent error of an arc is ~0.18 (h / R)^3 with not-a-knot ends (h = 17 mm)
    tol = 0.25 * (17.0 / radius) ** 3 + 1e-9
    np.testing.assert_allclose(r.free, exact, atol=tol)
    theta = 2 * np.arctan2(r.bone_quaternions_xyzw[1:, 2], r.bone_quaternions_xyzw[1:, 3])
    np.testing.assert_allclose(theta, exact, atol=tol)
    # bone origins on the circle at their rest arc lengths (the markers of this profile)
    np.testing.assert_allclose(r.bone_positions_mm[1:, :2], circle(profile, radius, s_bones), atol=0.05)
    # the rigid base never moves, the tip sits on the last marker along the last tangent
    np.testing.assert_allclose(r.bone_positions_mm[0], 0.0, atol=0)
    np.testing.assert_allclose(r.bone_quaternions_xyzw[0], [0, 0, 0, 1.0], atol=0)
    np.testing.assert_allclose(r.bone_positions_mm[-1, :2], circle(profile, radius)[-1], atol=1e-9)
    _, t_end = r.spline.evaluate([r.length_mm])
    np.testing.assert_allclose(quaternion_x_axis(r.bone_quaternions_xyzw[-1:]), np.c_[t_end, 0.0], atol=1e-12)


def test_positive_angle_bends_toward_plus_y_and_rotates_the_normal_by_90_degrees(core, profile):
    r = core.solve(circle(profile, 60.0))
    rot = quaternion_matrices(r.bone_quaternions_xyzw)
    _, tan = r.spline.evaluate(np.array([b.rest_s_mm for b in profile.bones[1:6]]) - 15.0)
    # bone x axis = tangent, bone y axis = tangent rotated by +90 degrees about z
    np.testing.assert_allclose(rot[1:6, :2, 0], tan, atol=1e-12)
    np.testing.assert_allclose(rot[1:6, :2, 1], np.c_[-tan[:, 1], tan[:, 0]], atol=1e-12)
    assert (r.free[1:] > 0).all()


def test_curling_past_half_a_turn_keeps_angles_continuous(core, profile):
    r = core.solve(circle(profile, 22.0))          # 85 / 22 = 3.9 rad of total bending
    assert r.free[-1] > np.pi
    assert (np.diff(r.free) > 0).all()


def test_pack_unpack_round_trip(core, profile):
    r = core.solve(circle(profile, 50.0))
    pos, quat, free = core.layout.unpack(r.packed)
    np.testing.assert_array_equal(pos, r.bone_positions_mm)
    np.testing.assert_array_equal(quat, r.bone_quaternions_xyzw)
    np.testing.assert_array_equal(free, r.free)
    np.testing.assert_allclose(core.layout.pack(pos, quat), r.packed, atol=1e-12)
    assert r.packed[core.layout.index("bellow_3.y_mm")] == r.bone_positions_mm[3, 1]
    with pytest.raises(ValueError, match="55 values"):
        core.layout.unpack(np.zeros(54))


def test_pose_from_free_inverts_the_free_vector(core):
    rng = np.random.default_rng(3)
    for _ in range(20):
        free = np.cumsum(rng.uniform(-0.2, 0.45, size=6))
        pos, quat = core.pose_from_free(free)
        np.testing.assert_allclose(core.free_from_pose(quat), free, atol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(quat, axis=1), 1.0, atol=1e-12)
        np.testing.assert_allclose(pos[0], 0.0)
        np.testing.assert_allclose(pos[1], [15.0, 0.0, 0.0])
        # consecutive bones stay one bellow pitch of arc apart: the chord is never longer
        gaps = np.linalg.norm(np.diff(pos[1:], axis=0), axis=1)
        assert (gaps <= 17.0 + 1e-9).all() and (gaps > 16.0).all()


@pytest.mark.parametrize("radius", [40.0, 100.0])
def test_pose_from_free_is_exact_on_an_arc_and_matches_solve(core, profile, radius):
    s_bones = np.array([b.rest_s_mm for b in profile.bones[1:]]) - 15.0
    pos, quat = core.pose_from_free(s_bones / radius)
    np.testing.assert_allclose(pos[1:, :2], circle(profile, radius, s_bones), atol=1e-9)
    r = core.solve(circle(profile, radius))
    pos2, quat2 = core.pose_from_free(r.free)
    np.testing.assert_allclose(quat2, r.bone_quaternions_xyzw, atol=1e-12)
    np.testing.assert_allclose(pos2, r.bone_positions_mm, atol=0.15)


def test_3d_markers_in_the_bending_plane_match_2d(core, profile):
    m2 = circle(profile, 50.0)
    r2 = core.solve(m2)
    r3 = core.solve(np.c_[m2, np.zeros(6)])
    np.testing.assert_allclose(r3.bone_positions_mm, r2.bone_positions_mm, atol=1e-9)
    np.testing.assert_allclose(r3.bone_quaternions_xyzw, r2.bone_quaternions_xyzw, atol=1e-12)
    np.testing.assert_allclose(r3.free, r2.free, atol=1e-12)


def test_3d_profile_free_vector_and_tilted_bending_plane(profile):
    core3 = ArmatureSolver(profile, planar=False)
    assert core3.layout.free_names[:2] == ("bellow_1.ry_rad", "bellow_1.rz_rad")
    assert len(core3.layout.free_names) == 12
    # the arc in a plane tilted by 30 degrees about x: the tangents leave the xy plane
    m2 = circle(profile, 50.0)
    a = np.radians(30.0)
    m3 = np.c_[m2[:, 0], m2[:, 1] * np.cos(a), m2[:, 1] * np.sin(a)]
    r = core3.solve(m3)
    _, tan = r.spline.evaluate(np.array([b.rest_s_mm for b in profile.bones[1:6]]) - 15.0)
    np.testing.assert_allclose(quaternion_x_axis(r.bone_quaternions_xyzw[1:6]), tan, atol=1e-12)
    pos, quat = core3.pose_from_free(r.free)
    np.testing.assert_allclose(quat, r.bone_quaternions_xyzw, atol=1e-12)
    np.testing.assert_allclose(pos, r.bone_positions_mm, atol=0.15)
    # planar markers in a 3D profile: ry = 0, rz = theta
    r2 = core3.solve(m2)
    np.testing.assert_allclose(r2.free[0::2], 0.0, atol=1e-12)
    np.testing.assert_allclose(r2.free[1::2], ArmatureSolver(profile).solve(m2).free, atol=1e-12)


def test_quaternion_helpers_round_trip():
    rng = np.random.default_rng(5)
    q = rng.normal(size=(50, 4))
    q /= np.linalg.norm(q, axis=1)[:, None]
    q *= np.where(q[:, 3] < 0, -1, 1)[:, None]
    np.testing.assert_allclose(matrix_quaternions(quaternion_matrices(q)), q, atol=1e-12)
    rv = rng.uniform(-1, 1, size=(10, 2))
    np.testing.assert_allclose(free_from_quaternions(quaternions_from_free(rv, False), False), rv.ravel(), atol=1e-12)
    m = pose_matrices(np.ones((3, 3)), np.tile([0, 0, 0, 1.0], (3, 1)))
    np.testing.assert_allclose(m[:, :3, 3], 1.0)


def test_wrong_marker_count_and_bad_config(core, profile):
    with pytest.raises(ValueError, match=r"\(6, 2\|3\)"):
        core.solve(np.zeros((5, 2)))
    cfg = ShapeConfig.from_profile(profile)
    with pytest.raises(ShapeConfigError, match="before marker 0"):
        ShapeConfig(bone_names=("a", "b"), parents=(-1, 0), bone_rest_s_mm=(0.0, 5.0), bone_rigid=(False, False),
                    marker_rest_s_mm=(10.0, 20.0))
    assert cfg.planar and cfg.end_condition == "not-a-knot"


def test_layout_without_free_bones():
    lay = PoseLayout(bone_names=("a",), free_bones=(), planar=True)
    assert lay.free_names == () and lay.n_parameters == 7


def test_solve_is_fast_enough(core, profile):
    import timeit
    m = circle(profile, 50.0)
    best = min(timeit.repeat(lambda: core.solve(m), number=200, repeat=5)) / 200
    assert best < 500e-6          # target 50 us (bench); loose here for shared machines


def test_bones_beyond_a_short_spline_continue_straight(core, profile):
    markers = np.c_[15.0 + 0.5 * marker_s(profile), np.zeros(6)]        # a spline of 42.5 mm
    r = core.solve(markers)
    np.testing.assert_allclose(r.bone_positions_mm[1:6, 0], [15.0, 32.0, 49.0, 66.0, 83.0], atol=1e-9)
    np.testing.assert_allclose(r.bone_positions_mm[6], [57.5, 0.0, 0.0], atol=1e-9)    # tip on the last marker
    np.testing.assert_allclose(r.free, 0.0, atol=1e-12)


def test_minimal_config_two_markers_one_sampled_bone():
    cfg = ShapeConfig(bone_names=("root", "seg", "end"), parents=(-1, 0, 1), bone_rest_s_mm=(0.0, 10.0, 30.0),
                      bone_rigid=(True, False, True), marker_rest_s_mm=(10.0, 30.0), sample_count=0)
    core = ArmatureSolver(config=cfg)
    th = 0.3
    r = core.solve(np.array([[10.0, 0.0], [10.0 + 20 * np.cos(th), 20 * np.sin(th)]]))
    np.testing.assert_allclose(r.free, [th, th], atol=1e-12)
    np.testing.assert_allclose(r.bone_positions_mm[2, :2], [10.0 + 20 * np.cos(th), 20 * np.sin(th)], atol=1e-9)
    pos, quat = core.pose_from_free(r.free)
    np.testing.assert_allclose(pos, r.bone_positions_mm, atol=1e-9)
    assert r.sample_points_mm.shape == (0, 2)
