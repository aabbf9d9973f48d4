import numpy as np
import pytest

from softtwin.sim.actuator import CommandGenerator, SimConfig, VirtualActuator
from softtwin.sim.kinematics import Obstacle


def _run(profile, seed, n=400):
    a = VirtualActuator(profile, seed=seed)
    return [a.step_auto(0.01) for _ in range(n)]


def test_same_seed_gives_identical_runs(profile):
    r1, r2 = _run(profile, 7), _run(profile, 7)
    for a, b in zip(r1, r2):
        assert a.t_ns == b.t_ns
        np.testing.assert_array_equal(a.counts, b.counts)
        np.testing.assert_array_equal(a.markers_mm, b.markers_mm)
        np.testing.assert_array_equal(a.bone_poses, b.bone_poses)
        assert a.contact == b.contact and a.obstacle == b.obstacle


def test_different_seeds_differ_but_share_the_unit_physics(profile):
    r1, r2 = _run(profile, 1, 100), _run(profile, 2, 100)
    assert not np.array_equal(np.array([s.counts for s in r1]), np.array([s.counts for s in r2]))
    assert not np.array_equal(np.array([s.commanded_pressure_kpa for s in r1]),
                              np.array([s.commanded_pressure_kpa for s in r2]))
    a, b = VirtualActuator(profile, seed=1), VirtualActuator(profile, seed=2)
    ang = a.kinematics.free_angles(50.0)
    np.testing.assert_array_equal(a.sensors.expected(ang), b.sensors.expected(ang))
    np.testing.assert_array_equal(ang, b.kinematics.free_angles(50.0))


def test_sample_contents(profile):
    a = VirtualActuator(profile, seed=0)
    s = a.step(0.01, 40.0)
    assert s.t_ns == 10_000_000
    assert s.counts.shape == (16,) and s.counts.dtype == np.uint16
    assert s.markers_mm.shape == (6, 2) and s.bone_poses.shape == (7, 3)
    assert s.bellow_angles_rad.shape == (5,)
    assert s.layer_mm.shape[1] == 2
    assert 0 < s.chamber_pressure_kpa < 40.0 and s.commanded_pressure_kpa == 40.0
    s2 = a.step(0.01, 40.0, t_ns=123)
    assert s2.t_ns == 123
    assert a.step(0.01, 40.0).t_ns == 123 + 10_000_000


def test_dynamics_settle_to_the_free_shape(profile):
    a = VirtualActuator(profile, seed=0)
    for _ in range(300):
        s = a.step(0.01, 60.0)
    assert s.chamber_pressure_kpa == pytest.approx(60.0, abs=1e-3)
    np.testing.assert_allclose(s.bellow_angles_rad, a.kinematics.free_angles(s.effective_pressure_kpa))


def test_hysteresis_visible_in_the_bending(profile):
    a = VirtualActuator(profile, seed=0)
    up = [a.step(2.0, p).bone_poses[-1, 2] for p in np.linspace(0, 90, 10)]
    down = [a.step(2.0, p).bone_poses[-1, 2] for p in np.linspace(90, 0, 10)][::-1]
    diff = np.array(down) - np.array(up)
    assert np.all(diff[2:-2] > 0.02)
    assert abs(diff[0]) < 1e-5 and abs(diff[-1]) < 1e-5


def test_obstacle_is_deferred_until_clear(profile):
    a = VirtualActuator(profile, seed=0)
    for _ in range(200):
        a.step(0.01, 80.0)
    wall = Obstacle("wall", (0.0, 40.0), normal=(0.0, -1.0))
    a.set_obstacle(wall)
    assert a.obstacle is None                        # the actuator is already beyond the wall
    for _ in range(300):
        s = a.step(0.01, 0.0)
    assert a.obstacle == wall
    for _ in range(300):
        s = a.step(0.01, 90.0)
    # contact is a stiff penalty on the elastic rod (50 N/mm per probe point): the ~4 N of full
    # pressure against the wall sink the layer by about 0.08 mm (docs/sim.md)
    assert s.contact and s.layer_mm[:, 1].max() <= 40.0 + 0.1
    a.set_obstacle(None)
    s = a.step(0.01, 90.0)
    assert a.obstacle is None and not s.contact


def test_live_programme_has_contact_and_free_phases(profile):
    a = VirtualActuator(profile, seed=3)
    samples = [a.step_auto(0.02) for _ in range(3000)]   # 60 s
    contact = np.array([s.contact for s in samples])
    # 4 % of this minute on the elastic rod (a frictionless rod near the tip lets the finger slip past)
    assert 0.02 < contact.mean() < 0.8
    cmd = np.array([s.commanded_pressure_kpa for s in samples])
    assert cmd.min() >= 0 and cmd.max() <= 90
    # smooth set-point changes: a raised-cosine ramp of >= 0.3 s over at most the full range
    assert np.abs(np.diff(cmd)).max() <= np.pi / 2 * 90 / 0.3 * 0.02 + 1e-9
    assert np.abs(np.diff(cmd, 2)).max() < 1.0
    for s in samples:
        if s.obstacle is not None:
            # the penalty contact's sink under the largest live forces
            assert s.obstacle.clearance(s.layer_mm[None])[0] >= -0.25


def test_command_generator_is_deterministic(kin):
    g1, g2 = CommandGenerator(kin, 5), CommandGenerator(kin, 5)
    c1 = [g1.step(0.05) for _ in range(500)]
    c2 = [g2.step(0.05) for _ in range(500)]
    assert c1 == c2
    assert any(c.obstacle is not None for c in c1) and any(c.obstacle is None for c in c1)


def test_config_is_used(profile):
    from softtwin.sim.pressure import PressureConfig
    a = VirtualActuator(profile, seed=0, config=SimConfig(pressure=PressureConfig(tau_s=1.0), t0_ns=5))
    s = a.step(1.0, 50.0)
    assert s.chamber_pressure_kpa == pytest.approx(50 * (1 - np.exp(-1)))
    assert s.t_ns == 5 + 1_000_000_000
