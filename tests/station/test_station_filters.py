"""The Tustin low-pass and the PI controller against their closed forms."""

import math

import numpy as np
import pytest

from softtwin.station.filters import (
    LowPass,
    LowPassConfig,
    PIConfig,
    PIController,
    lowpass_step_response,
    tustin_lowpass_coefficients,
)


def test_coefficients_match_the_closed_form():
    a, b = tustin_lowpass_coefficients(100.0, 1e-3)
    wt = 2 * math.pi * 100.0 * 1e-3
    assert a == pytest.approx(wt / (2 + wt), rel=1e-15)
    assert b == pytest.approx((wt - 2) / (2 + wt), rel=1e-15)
    assert a == pytest.approx(0.23905722, rel=1e-7) and b == pytest.approx(-0.52188555, rel=1e-7)
    assert 2 * a / (1 + b) == pytest.approx(1.0)  # unit DC gain


def test_step_response_is_the_closed_form_and_the_recurrence():
    f = LowPass()
    a, b = f.a, f.b
    y = [f.step(1.0) for _ in range(50)]
    expected = [lowpass_step_response(n, a, b) for n in range(50)]
    np.testing.assert_allclose(y, expected, rtol=0, atol=1e-14)
    # the recurrence written out by hand
    x_prev = y_prev = 0.0
    for n in range(50):
        y_n = a * 1.0 + a * x_prev - b * y_prev
        assert y[n] == pytest.approx(y_n, abs=1e-15)
        x_prev, y_prev = 1.0, y_n
    assert y[-1] == pytest.approx(1.0, abs=1e-12)


def test_attenuation_at_the_cutoff_and_beyond():
    """Sinusoids at the cut-off come out at -3 dB (Tustin without pre-warping is slightly off), at 400 Hz far below."""
    def gain(freq_hz):
        f = LowPass()
        t = np.arange(4000) * 1e-3
        y = np.array([f.step(v) for v in np.sin(2 * np.pi * freq_hz * t)])
        return np.abs(y[2000:]).max()
    assert gain(100.0) == pytest.approx(1 / math.sqrt(2), abs=0.05)
    assert gain(400.0) < 0.25
    assert gain(5.0) == pytest.approx(1.0, abs=0.01)


def test_reset_to_a_steady_state():
    f = LowPass(initial=2.5)
    assert f.step(2.5) == pytest.approx(2.5)


@pytest.mark.parametrize("kwargs", [dict(cutoff_hz=0), dict(cutoff_hz=-1), dict(period_s=0), dict(cutoff_hz=600),
                                    dict(cutoff_hz=float("nan"))])
def test_bad_filter_config(kwargs):
    with pytest.raises(ValueError):
        LowPassConfig(**kwargs)


def test_pi_proportional_and_integral_terms():
    pi = PIController(PIConfig(kp_per_bar=0.5, ki_per_bar_s=2.0, rate_hz=50.0))
    d1 = pi.step(1.0, 0.8)  # error 0.2: P 0.1, I 2 * 0.2 * 0.02 = 0.008
    assert d1 == pytest.approx(0.108)
    d2 = pi.step(1.0, 0.8)
    assert d2 == pytest.approx(0.116)
    assert pi.step(1.0, 1.0) == pytest.approx(0.016)  # the integral holds at zero error


def test_pi_output_limits():
    pi = PIController()
    assert pi.step(2.0, 0.0) == pytest.approx(0.7)
    assert pi.saturated
    pi.reset()
    assert pi.step(0.0, 2.0) == 0.0
    assert pi.saturated


def test_pi_anti_windup_stops_integrating_while_saturated():
    c = PIConfig(kp_per_bar=1.0, ki_per_bar_s=1.0)
    pi = PIController(c)
    for _ in range(500):  # 10 s of a large error: the output sits at 70 %
        assert pi.step(2.0, 0.0) == pytest.approx(0.7)
    wound = pi.integral
    assert wound <= c.duty_max
    # the error reverses: without anti-windup 10 s * 2 bar of integral (20) would hold the valve open
    d = pi.step(0.0, 0.5)
    assert d < 0.7
    for _ in range(10):
        d = pi.step(0.0, 0.5)
    assert d == 0.0


def test_pi_integral_grows_when_not_saturated_and_ignores_nan():
    pi = PIController(PIConfig(kp_per_bar=0.1, ki_per_bar_s=0.5))
    for _ in range(50):
        pi.step(1.0, 0.5)
    assert pi.integral == pytest.approx(50 * 0.5 * 0.5 * 0.02)
    before = pi.integral
    assert pi.step(1.0, float("nan")) == pytest.approx(before)
    assert pi.integral == before


@pytest.mark.parametrize("kwargs", [dict(kp_per_bar=-1), dict(ki_per_bar_s=float("inf")), dict(rate_hz=0),
                                    dict(duty_min=0.8), dict(duty_max=1.5)])
def test_bad_pi_config(kwargs):
    with pytest.raises(ValueError):
        PIConfig(**kwargs)
