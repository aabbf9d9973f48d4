"""The emulated plant: true state, hysteresis, sensors, outliers, seeding."""

import math

import numpy as np
import pytest

from softtwin.station.plant import Plant, PlantConfig, band_play


def _hold(plant, duty, seconds, dt=1e-3):
    for _ in range(int(round(seconds / dt))):
        st = plant.step(duty, dt)
    return st


def test_true_state_settles_at_the_static_gain():
    p = Plant(PlantConfig(pressure_glitch_per_s=0, strain_glitch_per_s=0))
    st = _hold(p, 0.25, 60.0)
    assert st.pressure_bar == pytest.approx(1.0, abs=0.03)
    assert st.bending_bar == pytest.approx(1.0, abs=0.05)
    assert st.curvature_per_mm == pytest.approx(0.02, rel=0.15)
    assert st.radius_mm == pytest.approx(1 / st.curvature_per_mm)
    assert st.strain_v > p.config.strain_offset_v
    assert Plant().state().radius_mm == math.inf


def test_open_loop_is_underdamped():
    p = Plant(PlantConfig(pressure_glitch_per_s=0, strain_glitch_per_s=0))
    trace = [p.step(0.25, 1e-3).pressure_bar for _ in range(60_000)]
    assert max(trace) > 1.02 * np.mean(trace[-5000:])


def test_band_play_hysteresis_closes_at_zero():
    y = 0.0
    up = []
    for x in np.linspace(0, 1, 11):
        y = band_play(y, x, 0.1)
        up.append(y)
    down = []
    for x in np.linspace(1, 0, 11):
        y = band_play(y, x, 0.1)
        down.append(y)
    assert up[5] == pytest.approx(0.45) and down[5] == pytest.approx(0.55)
    assert down[-1] == 0.0


def test_curvature_and_strain_differ_loading_and_unloading():
    p = Plant(PlantConfig(pressure_glitch_per_s=0, strain_glitch_per_s=0))
    rising, falling = [], []
    for duty, store in ((0.35, rising), (0.0, falling)):
        for _ in range(40_000):
            st = p.step(duty, 1e-3)
            store.append((st.bending_bar, st.curvature_per_mm, st.strain_v))
    r, f = np.array(rising), np.array(falling)
    at_r = r[np.argmin(np.abs(r[:20_000, 0] - 0.7))]
    at_f = f[np.argmin(np.abs(f[:, 0] - 0.7))]
    assert at_f[1] > at_r[1] * 1.1   # unloading stays more bent at the same bending
    assert at_f[2] > at_r[2]


def test_pressure_sensor_resolution_and_ripple():
    p = Plant(PlantConfig(pressure_glitch_per_s=0, strain_glitch_per_s=0))
    readings = []
    for _ in range(20_000):
        p.step(0.3, 1e-3)
        readings.append(p.measure(1e-3)[0])
    readings = np.array(readings)
    steps = readings / 0.1
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-9)
    valve = [p.valve_state(t, 0.3) for t in np.arange(0, 1, 1e-3)]
    assert sum(valve) == pytest.approx(300, abs=31)  # 30 Hz, 30 % open


def test_outliers_are_counted_and_seeded():
    def run(seed):
        p = Plant(PlantConfig(seed=seed, pressure_glitch_per_s=2.0, strain_glitch_per_s=2.0))
        out = []
        for _ in range(10_000):
            p.step(0.2, 1e-3)
            out.append(p.measure(1e-3))
        return np.array(out), p.glitches
    a, ga = run(1)
    b, gb = run(1)
    c, _ = run(2)
    np.testing.assert_array_equal(a, b)
    assert ga == gb and ga["pressure"] > 5 and ga["strain"] > 5
    assert not np.array_equal(a, c)


@pytest.mark.parametrize("kwargs", [dict(gain_bar_per_duty=0), dict(length_mm=-1), dict(bending_hysteresis=1.0),
                                    dict(pressure_noise_bar=-0.1), dict(pressure_glitch_bar=(2.0, 1.0)),
                                    dict(fill_time_constant_s=float("nan"))])
def test_bad_plant_config(kwargs):
    with pytest.raises(ValueError):
        PlantConfig(**kwargs)


def test_bad_step():
    with pytest.raises(ValueError):
        Plant().step(0.1, 0.0)
    assert Plant().step(float("nan"), 1e-3).duty == 0.0
