"""Linear blend skinning against hand-computed cases and the per-influence reference."""

import numpy as np
import pytest

from softtwin.profiles import load_profile
from softtwin.shape import ArmatureSolver, pose_matrices
from softtwin.skin import LinearBlendSkinning, Rig, RigError, bellows_rig, normalize_influences


def one_bone_rig(vertices, bone_at=(10.0, 0.0, 0.0)):
    v = np.asarray(vertices, dtype=np.float32)
    n = v.shape[0]
    inv = np.eye(4)[None].copy()
    inv[0, :3, 3] = -np.asarray(bone_at)
    joints = np.zeros((n, 4), np.uint16)
    weights = np.zeros((n, 4), np.float32)
    weights[:, 0] = 1
    return Rig(name="one", bone_names=("b",), parents=(-1,), rest_positions_mm=v,
               triangles=np.zeros((0, 3), np.uint32), joints=joints, weights=weights, inverse_bind=inv)


def rz(theta, at=(0.0, 0.0, 0.0)):
    m = np.eye(4)
    c, s = np.cos(theta), np.sin(theta)
    m[:2, :2] = [[c, -s], [s, c]]
    m[:3, 3] = at
    return m


def test_single_bone_rotates_a_known_vertex():
    # bone at (10, 0, 0); vertex 10 mm further along x; bone turned by 90 degrees about z in place
    lbs = LinearBlendSkinning(one_bone_rig([[20.0, 0.0, 0.0], [10.0, -5.0, 2.0]]))
    out = lbs.deform(rz(np.pi / 2, at=(10.0, 0.0, 0.0))[None])
    np.testing.assert_allclose(out, [[10.0, 10.0, 0.0], [15.0, 0.0, 2.0]], atol=1e-5)
    # the same bone moved to (0, 30, 0) and turned by 30 degrees
    out = lbs.deform(rz(np.pi / 6, at=(0.0, 30.0, 0.0))[None])
    np.testing.assert_allclose(out[0], [10 * np.cos(np.pi / 6), 30 + 10 * np.sin(np.pi / 6), 0.0], atol=1e-5)
    assert out.dtype == np.float32


def test_two_bone_blend_is_the_weighted_mean():
    v = np.array([[5.0, 1.0, 0.0]], np.float32)
    inv = np.tile(np.eye(4), (2, 1, 1))
    rig = Rig(name="two", bone_names=("a", "b"), parents=(-1, 0), rest_positions_mm=v,
              triangles=np.zeros((0, 3), np.uint32), joints=np.array([[0, 1, 0, 0]], np.uint16),
              weights=np.array([[0.25, 0.75, 0, 0]], np.float32), inverse_bind=inv)
    pose = np.stack([np.eye(4), rz(np.pi / 2)])
    out = LinearBlendSkinning(rig).deform(pose)
    np.testing.assert_allclose(out[0], 0.25 * np.array([5.0, 1, 0]) + 0.75 * np.array([-1.0, 5, 0]), atol=1e-5)


@pytest.fixture(scope="module")
def profile():
    return load_profile("bellows-finger")


@pytest.fixture(scope="module")
def rig(profile):
    return bellows_rig(profile, 10_000)


def test_rest_pose_reproduces_the_rest_mesh(rig, profile):
    lbs = LinearBlendSkinning(rig)
    core = ArmatureSolver(profile)
    rest = core.solve(np.c_[np.array(profile.markers.rest_s_mm), np.zeros(6)])
    out = lbs.deform_pose(rest.bone_positions_mm, rest.bone_quaternions_xyzw)
    np.testing.assert_allclose(out, rig.rest_positions_mm, atol=1e-4)
    np.testing.assert_allclose(lbs.deform(rig.bind_matrices), rig.rest_positions_mm, atol=1e-4)


def test_dense_product_matches_the_per_influence_loop(rig, profile):
    core = ArmatureSolver(profile)
    rng = np.random.default_rng(0)
    pos, quat = core.pose_from_free(np.cumsum(rng.uniform(0, 0.45, 6)))
    pose = pose_matrices(pos, quat)
    lbs = LinearBlendSkinning(rig)
    dense = lbs.deform(pose)
    np.testing.assert_allclose(dense, lbs.deform_gather(pose), atol=1e-3)
    buf = np.empty_like(dense)
    assert lbs.deform(pose, out=buf) is buf
    np.testing.assert_array_equal(buf, dense)


def test_rigid_parts_move_rigidly(rig, profile):
    core = ArmatureSolver(profile)
    pos, quat = core.pose_from_free(np.linspace(0.2, 1.2, 6))
    pose = pose_matrices(pos, quat)
    out = LinearBlendSkinning(rig).deform(pose)
    rest = rig.rest_positions_mm.astype(np.float64)
    base = rest[:, 0] <= 15.0
    np.testing.assert_allclose(out[base], rest[base], atol=1e-4)
    tip = rest[:, 0] >= 100.0
    expect = (pose[6] @ rig.inverse_bind[6] @ np.c_[rest[tip], np.ones(tip.sum())].T).T[:, :3]
    np.testing.assert_allclose(out[tip], expect, atol=1e-3)


def test_normalize_influences_keeps_the_largest_four():
    j = np.array([[0, 1, 2, 3, 4, 5]])
    w = np.array([[0.1, 0.3, 0.05, 0.25, 0.2, 0.1]])
    jn, wn = normalize_influences(j, w)
    assert jn.tolist() == [[1, 3, 4, 0]] or jn.tolist() == [[1, 3, 4, 5]]
    assert wn.sum() == pytest.approx(1.0, abs=1e-7) and (np.diff(wn[0]) <= 0).all()
    with pytest.raises(RigError, match="no influence"):
        normalize_influences(np.zeros((1, 2)), np.zeros((1, 2)))


def test_rig_validation():
    good = one_bone_rig([[0.0, 0.0, 0.0]])
    with pytest.raises(RigError, match="sum to 1"):
        Rig(name="x", bone_names=("b",), parents=(-1,), rest_positions_mm=good.rest_positions_mm,
            triangles=good.triangles, joints=good.joints, weights=good.weights * 0.5, inverse_bind=good.inverse_bind)
    with pytest.raises(RigError, match="bone that does not exist"):
        Rig(name="x", bone_names=("b",), parents=(-1,), rest_positions_mm=good.rest_positions_mm,
            triangles=good.triangles, joints=good.joints + 1, weights=good.weights, inverse_bind=good.inverse_bind)


@pytest.mark.parametrize("method", ["dense", "blocks"])
def test_methods_agree_with_the_reference(rig, profile, method):
    core = ArmatureSolver(profile)
    pos, quat = core.pose_from_free(np.linspace(0.3, 2.0, 6))
    pose = pose_matrices(pos, quat)
    lbs = LinearBlendSkinning(rig, method=method, min_run=256)
    assert lbs.method == method
    np.testing.assert_allclose(lbs.deform(pose), LinearBlendSkinning(rig).deform_gather(pose), atol=1e-3)
    one = LinearBlendSkinning(rig, method=method, threads=1)
    np.testing.assert_allclose(one.deform(pose), lbs.deform(pose), atol=1e-4)


def test_blocks_on_a_shuffled_mesh_fall_back_to_dense(rig):
    rng = np.random.default_rng(0)
    perm = rng.permutation(rig.n_vertices)
    shuffled = Rig(name="s", bone_names=rig.bone_names, parents=rig.parents,
                   rest_positions_mm=rig.rest_positions_mm[perm], triangles=np.zeros((0, 3), np.uint32),
                   joints=rig.joints[perm], weights=rig.weights[perm], inverse_bind=rig.inverse_bind)
    assert LinearBlendSkinning(shuffled).method == "dense"
    assert LinearBlendSkinning(rig).method == "blocks"
    with pytest.raises(ValueError, match="method"):
        LinearBlendSkinning(rig, method="sparse")
