"""Pure signal processing of the pressure-station firmware: the Tustin low-pass and the PI controller.

The firmware samples pressure and strain at 1 kHz and low-passes both with a first-order filter at
100 Hz discretised by Tustin's (bilinear) method without pre-warping, as the original firmware did:

    y[n] = a x[n] + a x[n-1] - b y[n-1],   a = w t / (2 + w t),   b = (w t - 2) / (2 + w t)

with ``w = 2 pi f_c`` and ``t`` the sample period. Its step response has the closed form
``y[n] = 1 - (1 - a) (-b)^n`` (unit step from n = 0, zero initial state), which the tests use.

The PI controller runs at 50 Hz on the filtered pressure and outputs the valve duty cycle, limited
to 0-70 % (the valves overheat above). Anti-windup by conditional integration: the integral does
not grow while the output is saturated in the direction of the error, so a long saturation (a
large step) does not leave a charged integrator that overshoots afterwards.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from softtwin.errors import ConfigError


def tustin_lowpass_coefficients(cutoff_hz: float, period_s: float) -> tuple[float, float]:
    """``(a, b)`` of the first-order Tustin low-pass (see the module docstring)."""
    if not (cutoff_hz > 0 and math.isfinite(cutoff_hz)):
        raise ValueError(f"cutoff_hz must be a positive number, got {cutoff_hz!r}")
    if not (period_s > 0 and math.isfinite(period_s)):
        raise ValueError(f"period_s must be a positive number, got {period_s!r}")
    wt = 2.0 * math.pi * cutoff_hz * period_s
    return wt / (2.0 + wt), (wt - 2.0) / (2.0 + wt)


def lowpass_step_response(n: int, a: float, b: float) -> float:
    """Closed form of the filter's unit-step response at sample ``n`` (0-based)."""
    return 1.0 - (1.0 - a) * (-b) ** n


@dataclass(frozen=True)
class LowPassConfig:
    cutoff_hz: float = 100.0
    period_s: float = 1e-3

    def __post_init__(self) -> None:
        tustin_lowpass_coefficients(self.cutoff_hz, self.period_s)
        if self.cutoff_hz >= 0.5 / self.period_s:
            raise ConfigError(f"cutoff {self.cutoff_hz} Hz is not below the Nyquist frequency {0.5 / self.period_s} Hz")


class LowPass:
    """The first-order Tustin low-pass with its state (previous input and output)."""

    def __init__(self, config: LowPassConfig | None = None, initial: float | None = None) -> None:
        self.config = config or LowPassConfig()
        self.a, self.b = tustin_lowpass_coefficients(self.config.cutoff_hz, self.config.period_s)
        self.reset(initial)

    def reset(self, value: float | None = None) -> None:
        """Zero state, or the steady state at ``value`` (so a filter started on a live signal does not ramp)."""
        v = 0.0 if value is None else float(value)
        self.x_prev = v
        self.y_prev = v

    def step(self, x: float) -> float:
        y = self.a * x + self.a * self.x_prev - self.b * self.y_prev
        self.x_prev, self.y_prev = float(x), y
        return y


@dataclass(frozen=True)
class PIConfig:
    """Gains in duty per bar and duty per bar-second; the output limits as duty fractions."""

    kp_per_bar: float = 1.0
    ki_per_bar_s: float = 0.3
    rate_hz: float = 50.0
    duty_min: float = 0.0
    duty_max: float = 0.7

    def __post_init__(self) -> None:
        for name in ("kp_per_bar", "ki_per_bar_s"):
            v = getattr(self, name)
            if not (v >= 0 and math.isfinite(v)):
                raise ConfigError(f"{name} must be a finite number >= 0, got {v!r}")
        if not (self.rate_hz > 0 and math.isfinite(self.rate_hz)):
            raise ConfigError(f"rate_hz must be positive, got {self.rate_hz!r}")
        if not (0.0 <= self.duty_min < self.duty_max <= 1.0):
            raise ConfigError(f"need 0 <= duty_min < duty_max <= 1, got {self.duty_min}, {self.duty_max}")

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz


class PIController:
    """PI pressure controller with output limits and conditional-integration anti-windup."""

    def __init__(self, config: PIConfig | None = None) -> None:
        self.config = config or PIConfig()
        self.integral = 0.0   # duty contributed by the integral term
        self.saturated = False

    def reset(self) -> None:
        self.integral = 0.0
        self.saturated = False

    def step(self, reference_bar: float, measured_bar: float) -> float:
        """One controller period: the duty to apply until the next call."""
        c = self.config
        error = reference_bar - measured_bar
        if not math.isfinite(error):
            return self._clamp(self.integral)  # a broken sample must not poison the integrator
        proportional = c.kp_per_bar * error
        unclamped = proportional + self.integral
        pushing_up = unclamped >= c.duty_max and error > 0
        pushing_down = unclamped <= c.duty_min and error < 0
        if not (pushing_up or pushing_down):
            self.integral += c.ki_per_bar_s * error * c.period_s
            # the integral alone never needs to leave the output range
            self.integral = min(max(self.integral, c.duty_min), c.duty_max)
        duty = self._clamp(proportional + self.integral)
        self.saturated = duty in (c.duty_min, c.duty_max) and duty != proportional + self.integral
        return duty

    def _clamp(self, value: float) -> float:
        c = self.config
        return min(max(value, c.duty_min), c.duty_max)
