"""Each sensor effect alone, against its documented magnitude (defaults in SensorEffectsConfig, docs/sim.md)."""

from dataclasses import replace

import numpy as np
import pytest

from softtwin.sim.actuator import SimConfig, VirtualActuator
from softtwin.sim.colour_sensor import SensorConfig
from softtwin.sim.sensor_effects import SensorEffectsConfig

QUIET = SensorConfig(shot_gain=0.0, read_noise_counts=0.0, outlier_rate=0.0)


def _actuator(profile, **effects):
    cfg = SimConfig(sensor=QUIET, effects=replace(SensorEffectsConfig.off(), **effects),
                    command=SimConfig().command.__class__(load_probability=0.0, obstacle_probability=0.0))
    return VirtualActuator(profile, seed=0, config=cfg)


def _hold(act, p, seconds, dt=0.05):
    return [act.step(dt, p) for _ in range(int(round(seconds / dt)))]


def test_all_off_depends_on_the_bend_alone(profile):
    a = _actuator(profile)
    s1 = _hold(a, 50.0, 5.0)[-1]
    s2 = _hold(a, 50.0, 60.0)[-1]
    np.testing.assert_array_equal(s1.counts, s2.counts)


def test_creep_after_a_step(profile):
    """A step in bend: the creep part (3 %) arrives with tau 20 s, so counts keep moving after the
    fast part (5 %, 0.3 s) has settled."""
    a = _actuator(profile, material_lag=True)
    early = _hold(a, 60.0, 3.0)[-1].counts.astype(float)
    late = _hold(a, 60.0, 120.0)[-1].counts.astype(float)
    b = _actuator(profile)
    target = _hold(b, 60.0, 3.0)[-1].counts.astype(float)
    start = _actuator(profile).step(0.05, 0.0).counts.astype(float)
    frac = np.abs(late - early).max() / np.abs(target - start).max()
    assert 0.01 < frac < 0.05
    assert np.abs(late - target).max() <= 2.0


def test_rate_dependent_hysteresis(profile):
    """A fast pressure cycle shows a wider loop in the counts than a slow one."""
    def loop_width(period_s):
        a = _actuator(profile, material_lag=True)
        dt = period_s / 200
        t = np.arange(400) * dt
        p = 45 - 45 * np.cos(2 * np.pi * t / period_s)
        c = np.array([a.step(dt, float(v)).counts for v in p], dtype=float)[200:]
        up, down = c[50], c[150]           # the same pressure (mid-stroke) rising and falling
        return float(np.abs(up - down).max())
    assert loop_width(1.0) > 1.5 * loop_width(20.0)


def test_temperature_drift(profile):
    """Warm-up of 4 C with tau 600 s at -0.35 %/C on G: about -1.4 % after an hour at a fixed bend."""
    a = _actuator(profile, temperature=True, wander_c=0.0)
    c0 = _actuator(profile).step(5.0, 40.0).counts.astype(float)
    c1 = _hold(a, 40.0, 3600.0, dt=5.0)[-1]
    assert c1.temperature_c == pytest.approx(23.0 + 4.0 * (1 - np.exp(-6)), abs=0.01)
    rel = c1.counts.astype(float) / c0 - 1
    assert rel[1] == pytest.approx(-0.0035 * 4.0, abs=0.002)      # s0.g


def test_light_leak_on_one_sensor(profile):
    a = _actuator(profile, light_leak=True)
    b = _actuator(profile)
    d = np.array([(x.counts.astype(float) - y.counts.astype(float))
                  for x, y in zip(_hold(a, 30.0, 600.0, dt=1.0), _hold(b, 30.0, 600.0, dt=1.0))])
    per_sensor = np.abs(d).reshape(len(d), 4, 4).max(axis=(0, 2))
    assert (per_sensor > 0).sum() == 1
    s = int(np.argmax(per_sensor))
    assert s == a.effects.leak_sensor and 0 < d[:, 4 * s + 3].max() <= 150.0 + 1


def test_saturation_soft_knee(profile):
    a = _actuator(profile, saturation=True)
    counts = np.array([a.step(0.05, 90.0).counts for _ in range(40)])
    assert counts.max() < 10240
    fx = a.effects
    assert fx.adc([9000.0])[0] == 9000.0 and 9216 < fx.adc([12000.0])[0] < 10240


def test_sensor_dies_mid_session(profile):
    a = _actuator(profile, death=True, death_at_s=10.0, death_mode="zero")
    before = _hold(a, 40.0, 9.0)[-1].counts
    after = _hold(a, 40.0, 2.0)[-1].counts
    k = a.effects.death_sensor
    assert before[4 * k:4 * k + 4].min() > 0 and not after[4 * k:4 * k + 4].any()
    others = np.delete(after, range(4 * k, 4 * k + 4))
    assert others.min() > 0


def test_unit_b_is_a_second_print(profile):
    """Another unit seed: the same design (hues within a few tenths of a radian), different counts."""
    a = VirtualActuator(profile, seed=0)
    b = VirtualActuator(profile, seed=0, config=SimConfig().for_unit(7))
    assert np.abs(a.sensors.h0 - b.sensors.h0).max() < 0.6
    assert not np.array_equal(a.sensors.expected(a.kinematics.free_angles(50.0)),
                              b.sensors.expected(b.kinematics.free_angles(50.0)))
