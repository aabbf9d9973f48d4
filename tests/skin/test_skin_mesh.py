"""The procedural bellows mesh and its ramp weights."""

import numpy as np
import pytest

from softtwin.profiles import load_profile
from softtwin.skin import bellows_rig, ramp_weights
from softtwin.skin.mesh import bellows_mesh, signed_volume


@pytest.fixture(scope="module")
def profile():
    return load_profile("bellows-finger")


@pytest.fixture(scope="module")
def rig(profile):
    return bellows_rig(profile, 10_000)


@pytest.mark.parametrize("n", [2_000, 10_000, 30_000])
def test_vertex_count_within_a_few_percent(profile, n):
    v, t = bellows_mesh(profile.actuator, n)
    assert abs(v.shape[0] - n) / n < 0.03
    assert v.dtype == np.float32 and t.dtype == np.uint32


def test_closed_and_outward(rig, profile):
    t = rig.triangles.astype(np.int64)
    edges = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert (counts == 2).all()                        # every edge shared by exactly two triangles
    # directed edges appear once each way: consistent orientation
    directed = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    assert np.unique(directed, axis=0).shape[0] == directed.shape[0]
    vol = signed_volume(rig.rest_positions_mm, rig.triangles)
    box = profile.actuator.length_mm * profile.actuator.width_mm * profile.actuator.height_mm
    assert 0.4 * box < vol < box


def test_geometry_follows_the_frame_convention(rig, profile):
    v = rig.rest_positions_mm
    act = profile.actuator
    np.testing.assert_allclose(v.min(axis=0), [0.0, -act.height_mm, -act.width_mm / 2], atol=1e-4)
    np.testing.assert_allclose(v.max(axis=0), [act.length_mm, 0.0, act.width_mm / 2], atol=1e-4)
    # the top face (the inextensible layer) is flat at y = 0 over the whole length
    top = v[np.abs(v[:, 1]) < 1e-4]
    assert top[:, 0].min() < 1.0 and top[:, 0].max() > act.length_mm - 1.0
    # corrugated: the bellow walls are much shallower than the chambers
    walls = np.abs(v[:, 0] - 49.0) < 0.5
    chambers = np.abs(v[:, 0] - 57.5) < 0.5
    assert v[walls, 1].min() > -0.5 * act.height_mm and v[chambers, 1].min() < -0.95 * act.height_mm


def test_weights_sum_to_one_with_at_most_four_influences(rig):
    assert rig.weights.shape == (rig.n_vertices, 4)
    np.testing.assert_allclose(rig.weights.sum(axis=1), 1.0, atol=1e-6)
    assert rig.max_influences <= 4 and (rig.weights >= 0).all()
    assert ((rig.weights > 0).sum(axis=1) >= 1).all()


def test_each_bone_owns_its_bellow_and_the_rigid_parts(rig, profile):
    x = rig.rest_positions_mm[:, 0]
    main = rig.joints[np.arange(rig.n_vertices), np.argmax(rig.weights, axis=1)]
    full = rig.weights[:, 0] > 0.999
    assert (main[(x <= 15.0)] == 0).all() and full[x <= 15.0].all()            # rigid base
    assert (main[(x >= 100.0)] == 6).all() and full[x >= 100.0].all()          # rigid tip
    for k in range(1, 6):
        centre = 15.0 + 17.0 * (k - 1) + 8.5
        inside = np.abs(x - centre) < 1.5
        assert (main[inside] == k).all() and full[inside].all()


def test_ramp_blends_across_a_wall(profile):
    x = np.array([32.0 - 3.4, 32.0 - 1.7, 32.0, 32.0 + 1.7, 32.0 + 3.4])
    j, w = ramp_weights(x, profile.bones, ramp_mm=6.8)
    wb = np.zeros((5, 7))
    for k in range(4):
        np.add.at(wb, (np.arange(5), j[:, k]), w[:, k])
    np.testing.assert_allclose(wb[:, 1], [1.0, 0.75, 0.5, 0.25, 0.0], atol=1e-6)
    np.testing.assert_allclose(wb[:, 2], [0.0, 0.25, 0.5, 0.75, 1.0], atol=1e-6)


def test_wide_ramps_reach_four_influences_and_stay_normalised(profile):
    rig = bellows_rig(profile, 3_000, ramp_mm=60.0, max_influences=4)
    assert rig.max_influences == 4
    np.testing.assert_allclose(rig.weights.sum(axis=1), 1.0, atol=1e-6)
    rig1 = bellows_rig(profile, 3_000, ramp_mm=60.0, max_influences=1)
    assert rig1.max_influences == 1
