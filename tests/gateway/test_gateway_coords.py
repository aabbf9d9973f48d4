"""softtwin -> Unity axes and parent-relative poses, checked numerically."""

from __future__ import annotations

import math

import numpy as np
import pytest

from softtwin.gateway.coords import (
    SOFTTWIN_TO_UNITY,
    PoseError,
    from_parent_relative,
    positions_to_unity_m,
    quaternion_matrix,
    quaternion_multiply,
    quaternions_to_unity,
    rotate,
    to_parent_relative,
    unity_local_poses,
)

AXES = {"x": np.array([1.0, 0, 0]), "y": np.array([0, 1.0, 0]), "z": np.array([0, 0, 1.0])}
# where each softtwin axis lands in Unity: x (along the actuator) -> +Z (forward), y (bending side) -> -X, z -> +Y (up)
UNITY_AXIS_OF = {"x": np.array([0, 0, 1.0]), "y": np.array([-1.0, 0, 0]), "z": np.array([0, 1.0, 0])}


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    return np.array([*(axis * math.sin(angle / 2)), math.cos(angle / 2)])


def _random_quaternions(rng, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_axis_map_is_the_documented_one_and_improper():
    assert np.linalg.det(SOFTTWIN_TO_UNITY) == pytest.approx(-1.0)
    np.testing.assert_allclose(positions_to_unity_m([[1000.0, 2000.0, 3000.0]]), [[-2.0, 3.0, 1.0]])
    q = np.array([0.1, 0.2, 0.3, 0.9])
    q = q / np.linalg.norm(q)
    documented = np.array([-q[1], q[2], q[0], -q[3]])  # (-qy, qz, qx, -qw), the same rotation as its negative
    got = quaternions_to_unity(q[None])[0]
    assert np.allclose(got, documented) or np.allclose(got, -documented)


@pytest.mark.parametrize("name", ["x", "y", "z"])
@pytest.mark.parametrize("angle", [math.pi / 2, 0.3, -1.1])
def test_rotation_about_each_softtwin_axis_lands_on_the_matching_unity_axis(name, angle):
    q = _axis_angle(AXES[name], angle)
    qu = quaternions_to_unity(q[None])[0]
    axis_u = qu[:3] / np.linalg.norm(qu[:3])
    target = UNITY_AXIS_OF[name]
    # the rotation axis is the Unity image of the softtwin axis, up to the sense handedness imposes
    assert abs(abs(axis_u @ target) - 1.0) < 1e-12
    # the sense: a vector rotated in softtwin, then mapped, equals the mapped vector rotated by the Unity
    # quaternion with the standard formula (what Unity's Quaternion * Vector3 computes)
    for v in ([1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [0.3, -0.5, 0.8]):
        v = np.array(v)
        expected = SOFTTWIN_TO_UNITY @ (quaternion_matrix(q) @ v)
        np.testing.assert_allclose(quaternion_matrix(qu) @ (SOFTTWIN_TO_UNITY @ v), expected, atol=1e-12)
    # the right sense in a left-handed frame: positive angles turn the other way round the mapped axis
    assert np.sign(axis_u @ target) == -np.sign(math.sin(angle / 2))


def test_a_quarter_turn_about_x_takes_the_bending_side_up():
    """softtwin: +90 deg about x takes y to z. Unity: -X (softtwin y) goes to +Y (softtwin z)."""
    qu = quaternions_to_unity(_axis_angle(AXES["x"], math.pi / 2)[None])[0]
    np.testing.assert_allclose(quaternion_matrix(qu) @ np.array([-1.0, 0, 0]), [0, 1.0, 0], atol=1e-12)


def test_random_rotations_convert_as_a_conjugation():
    rng = np.random.default_rng(1)
    for q in _random_quaternions(rng, 200):
        r = quaternion_matrix(q)
        ru = quaternion_matrix(quaternions_to_unity(q[None])[0])
        np.testing.assert_allclose(ru, SOFTTWIN_TO_UNITY @ r @ SOFTTWIN_TO_UNITY.T, atol=1e-12)


def test_parent_relative_round_trip_and_it_commutes_with_the_axis_change():
    rng = np.random.default_rng(2)
    parents = [-1, 0, 1, 1, 3, 0, 5]
    p = rng.normal(scale=30.0, size=(7, 3))
    q = _random_quaternions(rng, 7)
    lp, lq = to_parent_relative(p, q, parents)
    bp, bq = from_parent_relative(lp, lq, parents)
    np.testing.assert_allclose(bp, p, atol=1e-10)
    for a, b in zip(bq, q):
        assert abs(abs(a @ b) - 1.0) < 1e-12  # the same rotation (q and -q)
    # bone 4's local pose: its base-frame pose seen from bone 3
    inv3 = q[3] * np.array([-1, -1, -1, 1.0])
    np.testing.assert_allclose(lp[4], rotate(inv3[None], (p[4] - p[3])[None])[0], atol=1e-10)
    np.testing.assert_allclose(lq[4], quaternion_multiply(inv3[None], q[4][None])[0], atol=1e-12)
    # local in Unity == local of the Unity base-frame poses
    up, uq = unity_local_poses(p, q, parents, relative_to_parent=False)
    up2, uq2 = to_parent_relative(positions_to_unity_m(p), quaternions_to_unity(q), parents)
    np.testing.assert_allclose(up, up2, atol=1e-12)
    for a, b in zip(uq, uq2):
        assert abs(abs(a @ b) - 1.0) < 1e-12


def test_already_relative_poses_are_only_converted():
    q = np.tile([0, 0, 0, 1.0], (2, 1))
    p = np.array([[0, 0, 0], [10.0, 0, 0]])
    up, _ = unity_local_poses(p, q, [-1, 0], relative_to_parent=True)
    np.testing.assert_allclose(up, [[0, 0, 0], [0, 0, 0.01]])


@pytest.mark.parametrize("positions, quaternions, parents, match", [
    ([[0, 0, float("nan")]], [[0, 0, 0, 1.0]], [-1], "non-finite"),
    ([[0, 0, 0]], [[0, 0, 0, float("inf")]], [-1], "non-finite"),
    ([[0, 0, 0], [1, 0, 0]], [[0, 0, 0, 1.0]], [-1, 0], "orientation values"),
    ([[0, 0, 0]], [[0, 0, 0, 2.0]], [-1], "unit quaternion"),
    ([[0, 0, 0]] * 2, [[0, 0, 0, 1.0]] * 2, [1, 0], "cycle"),
    ([[0, 0, 0]] * 2, [[0, 0, 0, 1.0]] * 2, [-1, 7], "out of range"),
    ([], [], [], "no bones"),
])
def test_invalid_poses_are_refused(positions, quaternions, parents, match):
    with pytest.raises(PoseError, match=match):
        unity_local_poses(np.array(positions, dtype=float), np.array(quaternions, dtype=float), parents, False)
