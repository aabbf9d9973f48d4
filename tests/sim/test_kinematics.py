import math

import numpy as np
import pytest

from softtwin.sim.kinematics import BendConfig, Kinematics, Obstacle


@pytest.fixture(scope="module")
def kin(profile):
    """These tests pin the first simulator's model (one arc per bellow, contact by straightening):
    `BendConfig(model="arcs")`. The elastic rod, the default, is tested in test_rod.py."""
    return Kinematics(profile, BendConfig(model="arcs"))


def _arc_length(points):
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())


def test_zero_pressure_is_straight(profile, kin):
    s = kin.solve(0.0)
    rest = np.array(profile.markers.rest_s_mm)
    np.testing.assert_allclose(s.markers_mm[:, 0], rest, atol=1e-12)
    np.testing.assert_allclose(s.markers_mm[:, 1], 0.0, atol=1e-12)
    np.testing.assert_allclose(s.angles_rad, 0.0)
    bones = np.array([b.rest_s_mm for b in profile.bones])
    np.testing.assert_allclose(s.bone_poses, np.c_[bones, np.zeros((len(bones), 2))], atol=1e-12)
    assert not s.contact


@pytest.mark.parametrize("p", [0.0, 7.0, 33.0, 61.0, 90.0])
def test_inextensible_layer_keeps_its_length(profile, kin, p):
    s = kin.solve(p)
    total = profile.actuator.length_mm
    # dense curve from the closed form: its polyline is a chord approximation, so sample finely
    fine = np.linspace(0, total, 4001)
    pts, _ = kin.positions_at(s.angles_rad, fine)
    assert _arc_length(pts[0]) == pytest.approx(total, rel=1e-5)
    # every bellow is an arc of fixed length: chord = L sinc(theta / 2) between its boundary markers
    L = profile.actuator.bellow_pitch_mm
    chords = np.linalg.norm(np.diff(s.markers_mm, axis=0), axis=1)
    th = s.angles_rad
    expected = np.where(th > 0, 2 * L * np.sin(th / 2) / np.where(th > 0, th, 1), L)
    np.testing.assert_allclose(chords, expected, rtol=1e-12)
    # the marker 0 on the rigid base never moves
    np.testing.assert_allclose(s.markers_mm[0], [profile.markers.rest_s_mm[0], 0.0], atol=1e-12)


def test_layer_length_with_contact(profile, kin):
    ob = Obstacle("wall", (0.0, 55.0), normal=(0.0, -1.0))
    s = kin.solve(85.0, ob)
    assert s.contact
    fine = np.linspace(0, profile.actuator.length_mm, 4001)
    pts, _ = kin.positions_at(s.angles_rad, fine)
    assert _arc_length(pts[0]) == pytest.approx(profile.actuator.length_mm, rel=1e-5)


def test_monotonic_bending_without_obstacle(kin):
    ps = np.linspace(0, 90, 91)
    angles = np.array([kin.solve(p).angles_rad for p in ps])
    assert np.all(np.diff(angles, axis=0) > 0)
    tips = np.array([kin.solve(p).bone_poses[-1, 2] for p in ps])
    assert np.all(np.diff(tips) > 0)
    # per-bellow curves differ slightly (unit spread) but stay within the profile's limits
    assert np.ptp(angles[-1]) > 0.01
    assert np.all(angles[-1] < 0.45 * 1.07)


def test_bone_headings_are_cumulative_bellow_angles(kin):
    s = kin.solve(70.0)
    cum = np.concatenate([[0.0], np.cumsum(s.angles_rad)])
    np.testing.assert_allclose(s.bone_poses[1:, 2], cum, atol=1e-12)
    np.testing.assert_allclose(s.bone_poses[1:, :2], s.markers_mm, atol=1e-12)


def test_wall_stops_the_tip_while_proximal_bellows_keep_bending(kin):
    ob = Obstacle("wall", (0.0, 55.0), normal=(0.0, -1.0))   # a ceiling at y = 55 mm
    p1 = kin.first_contact_kpa(ob)
    assert 20 < p1 < 80
    ps = np.linspace(p1 + 1.0, 90.0, 30)
    shapes = [kin.solve(p, ob) for p in ps]
    assert all(s.contact for s in shapes)
    for s in shapes:
        assert s.clearance_mm >= 0.0
        assert s.layer_mm[:, 1].max() <= 55.0 + 1e-9        # no penetration, tip end included
    first = np.array([s.angles_rad[0] for s in shapes])
    assert np.all(np.diff(first) > 0)                        # bellow 1 keeps bending with pressure
    free = np.array([kin.free_angles(p) for p in ps])
    np.testing.assert_allclose(first, free[:, 0], rtol=1e-12)
    # the bending is redistributed: distal bellows end below their free angles
    assert shapes[-1].angles_rad[-1] < 0.5 * free[-1, -1]
    # the tip end touches the wall (it is stopped, not just short of it)
    assert shapes[-1].layer_mm[-1, 1] == pytest.approx(55.0, abs=0.05)


def test_contact_angles_are_continuous_in_pressure(kin):
    ob = Obstacle("wall", (0.0, 55.0), normal=(0.0, -1.0))
    ps = np.linspace(30, 90, 301)
    a = np.array([kin.solve(p, ob).angles_rad for p in ps])
    b = np.array([kin.solve(p + 1e-3, ob).angles_rad for p in ps])
    assert np.abs(b - a).max() < 1e-3          # no jumps, also across contact and stage changes
    assert np.abs(np.diff(a, axis=0)).max() < 0.05


def test_point_obstacle_is_not_penetrated(kin):
    free = kin.solve(40.0)
    q = free.markers_mm[3]
    heading = free.bone_poses[4, 2]
    n = np.array([-math.sin(heading), math.cos(heading)])
    ob = Obstacle("point", tuple(q + 4.0 * n), radius_mm=4.0)
    for p in np.linspace(0, 90, 46):
        s = kin.solve(p, ob)
        assert s.clearance_mm >= -1e-9
        assert s.contact == (p >= kin.first_contact_kpa(ob))
    p1 = kin.first_contact_kpa(ob)
    assert p1 == pytest.approx(40.0, abs=1.0)
    # just past contact the proximal bellow still follows the pressure, the distal ones are held
    s = kin.solve(p1 + 2.0, ob)
    assert s.angles_rad[0] == pytest.approx(kin.free_angles(p1 + 2.0)[0])
    assert s.angles_rad[-1] < kin.free_angles(p1)[-1]
    # and the actuator ends up stopped below its free shape
    assert np.all(kin.solve(90.0, ob).angles_rad <= kin.free_angles(90.0) + 1e-12)


def test_random_obstacles_are_hit_near_the_requested_pressure(kin):
    rng = np.random.default_rng(5)
    hits = []
    for _ in range(40):
        hit = rng.uniform(20, 80)
        ob = kin.sample_obstacle(rng, hit)
        assert ob is not None
        assert ob.clearance(kin.dense(np.zeros((1, kin.n))))[0] >= 1.0
        hits.append((hit, kin.first_contact_kpa(ob)))
        for p in (hit, 90.0):
            assert kin.solve(p, ob).clearance_mm >= -1e-9
    hits = np.array(hits)
    assert np.all(hits[:, 1] <= hits[:, 0] + 0.5)            # touched no later than requested
    assert np.median(hits[:, 0] - hits[:, 1]) < 1.0


def test_obstacle_validation():
    with pytest.raises(ValueError):
        Obstacle("cube", (0, 0))
    with pytest.raises(ValueError):
        Obstacle("wall", (0, 0), normal=(0, 0))
    assert Obstacle("wall", (0, 0), normal=(0, -3)).normal == (0.0, -1.0)


def test_unit_spread_is_fixed_by_unit_seed(profile):
    from softtwin.sim.kinematics import BendConfig
    a, b = Kinematics(profile), Kinematics(profile)
    np.testing.assert_array_equal(a.free_angles(50.0), b.free_angles(50.0))
    c = Kinematics(profile, BendConfig(unit_seed=1))
    assert not np.array_equal(a.free_angles(50.0), c.free_angles(50.0))
