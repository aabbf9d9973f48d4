import math

import numpy as np
import pytest

from softtwin.sim.pressure import PressureConfig, PressureModel


def test_first_order_step_response():
    m = PressureModel(90.0, PressureConfig(tau_s=0.2))
    p, _ = m.step(0.2, 60.0)
    assert p == pytest.approx(60.0 * (1 - math.exp(-1)), rel=1e-12)


def test_result_does_not_depend_on_step_size():
    a, b = PressureModel(90.0), PressureModel(90.0)
    for _ in range(100):
        a.step(0.01, 70.0)
    b.step(1.0, 70.0)
    assert a.chamber_kpa == pytest.approx(b.chamber_kpa, rel=1e-12)
    assert a.effective_kpa == pytest.approx(b.effective_kpa, rel=1e-12)


def test_command_is_clipped_to_the_profile_range():
    m = PressureModel(90.0)
    m.step(10.0, 500.0)
    assert m.chamber_kpa <= 90.0
    m.step(10.0, -50.0)
    assert m.chamber_kpa >= 0.0


def _sweep(m, values, dt=0.05, settle=1.5):
    out = []
    for v in values:
        m.step(settle, v)
        out.append(m.effective_kpa)
    return np.array(out)


def test_hysteresis_loop_up_and_down_differ():
    m = PressureModel(90.0)
    grid = np.linspace(0, 90, 19)
    up = _sweep(m, grid)
    down = _sweep(m, grid[::-1])[::-1]
    mid = slice(3, -3)
    assert np.all(down[mid] > up[mid] + 1.0)       # the descending branch lies above
    assert np.all(np.diff(up) > 0) and np.all(np.diff(down) > 0)


def test_released_actuator_returns_to_zero():
    m = PressureModel(90.0)
    m.step(2.0, 90.0)
    m.step(20.0, 0.0)
    assert m.effective_kpa < 1e-6


def test_invalid_config():
    with pytest.raises(ValueError):
        PressureConfig(tau_s=0)
    with pytest.raises(ValueError):
        PressureConfig(play_radii_kpa=(1.0,), play_weights=(0.5, 0.5))
