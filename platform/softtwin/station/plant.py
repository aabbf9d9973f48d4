"""The emulated pump-and-chamber plant of the pressure station and the flex finger it inflates (pure).

States, integrated at the firmware's 1 kHz (``step(duty, dt_s)``):

- chamber pressure ``p`` (bar, gauge): filled through the PWM valve from the pump at a rate set by
  ``fill_time_constant_s`` towards ``gain_bar_per_duty * valve_open``, and drawn down by the volume
  the finger sweeps as it bends (``volume_coupling``);
- bending ``theta`` (in bar-equivalent: the pressure it would settle at): a slow, lightly damped
  mass-spring-damper driven by the pressure (``bending_omega_rad_s``, ``bending_damping``).

Together they make the open loop slow and underdamped: a constant duty settles in about 15 s
(10-90 % rise 16 s, ~5 % overshoot) because the bending keeps swallowing the air; the PI controller
pushes the valve to its 70 % limit and gets there in about 3 s. The valve is a 30 Hz square wave of
the commanded duty (so the flow, and the pressure, carry ripple at 30 Hz), plus a fast inlet
pulsation ``ripple_bar`` seen by the pressure sensor at the inlet.

Rate-independent hysteresis between pressure, bending and strain: a band play operator of relative
width ``w`` (the output stays put while it is within ``x (1 +- w)``), which closes at zero, applied
to the bending for the curvature and to the curvature for the flex sensor's voltage. So loading and
unloading give different curvature and strain at the same pressure.

Sensors: pressure quantised to ``pressure_resolution_bar`` (0.1 bar) after noise, strain voltage
with noise; occasional outliers per modality as short glitches (a spike lasting ``glitch_s``).
Everything random comes from one seeded generator: the same seed gives the same run.

The TRUE state (:class:`PlantState`: ``pressure_bar``, ``curvature_per_mm``, ``strain_v``, ...)
is what a virtual camera renders and what ``truth/radius`` publishes; :meth:`Plant.measure` is what
the board's ADC sees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from softtwin.errors import ConfigError


@dataclass(frozen=True)
class PlantConfig:
    gain_bar_per_duty: float = 4.0          # steady pressure with the valve always open
    fill_time_constant_s: float = 2.0
    bending_omega_rad_s: float = 0.2
    bending_damping: float = 0.2
    volume_coupling: float = 1.0            # bar lost per bar-equivalent/s of bending speed, times 1 s
    pwm_hz: float = 30.0
    ripple_bar: float = 0.04                # inlet pulsation amplitude at full valve swing
    ripple_time_constant_s: float = 0.004
    curvature_per_mm_per_bar: float = 0.02  # 1/mm of curvature per bar of bending (radius 50 mm at 1 bar)
    bending_hysteresis: float = 0.12        # relative band width pressure -> curvature
    strain_offset_v: float = 1.0
    strain_v_mm: float = 40.0               # volts per (1/mm) of curvature
    strain_hysteresis: float = 0.08         # relative band width curvature -> strain
    pressure_noise_bar: float = 0.03
    pressure_resolution_bar: float = 0.1
    strain_noise_v: float = 0.003
    strain_resolution_v: float = 3.3 / 4096  # 12-bit ADC on 3.3 V
    pressure_glitch_per_s: float = 0.3
    strain_glitch_per_s: float = 0.3
    glitch_s: float = 0.03
    pressure_glitch_bar: tuple[float, float] = (0.5, 1.5)
    strain_glitch_v: tuple[float, float] = (0.3, 1.0)
    length_mm: float = 100.0                # the finger's length (the camera renders the arc with it)
    seed: int = 0

    def __post_init__(self) -> None:
        positive = ("gain_bar_per_duty", "fill_time_constant_s", "bending_omega_rad_s", "pwm_hz",
                    "ripple_time_constant_s", "curvature_per_mm_per_bar", "strain_v_mm",
                    "pressure_resolution_bar", "strain_resolution_v", "glitch_s", "length_mm")
        for name in positive:
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigError(f"PlantConfig.{name} must be a positive number, got {v!r}")
        non_negative = ("bending_damping", "volume_coupling", "ripple_bar", "bending_hysteresis",
                        "strain_hysteresis", "pressure_noise_bar", "strain_noise_v", "pressure_glitch_per_s",
                        "strain_glitch_per_s")
        for name in non_negative:
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ConfigError(f"PlantConfig.{name} must be a number >= 0, got {v!r}")
        if self.bending_hysteresis >= 1 or self.strain_hysteresis >= 1:
            raise ConfigError("hysteresis band widths are relative and must be below 1")
        for name in ("pressure_glitch_bar", "strain_glitch_v"):
            lo, hi = getattr(self, name)
            if not 0 <= lo <= hi:
                raise ConfigError(f"PlantConfig.{name} must be (lo, hi) with 0 <= lo <= hi")


@dataclass(frozen=True)
class PlantState:
    """The true state at ``t_s`` (simulated seconds since the plant started)."""

    t_s: float
    pressure_bar: float
    bending_bar: float
    curvature_per_mm: float
    strain_v: float
    valve_open: bool
    duty: float

    @property
    def radius_mm(self) -> float:
        """Radius of curvature; ``inf`` when straight."""
        return math.inf if self.curvature_per_mm <= 0 else 1.0 / self.curvature_per_mm


def band_play(previous: float, x: float, width: float) -> float:
    """Rate-independent hysteresis: ``previous`` unless it leaves ``[x (1 - w), x (1 + w)]`` (for x >= 0,
    mirrored below 0), then the nearest edge. Loading lags below x, unloading stays above."""
    lo, hi = sorted((x * (1.0 - width), x * (1.0 + width)))
    return min(max(previous, lo), hi)


class _Glitch:
    """Short outlier spikes arriving as a Poisson process."""

    def __init__(self, rate_per_s: float, duration_s: float, size: tuple[float, float], rng: np.random.Generator):
        self.rate_per_s, self.duration_s, self.size, self.rng = rate_per_s, duration_s, size, rng
        self.remaining_s = 0.0
        self.offset = 0.0
        self.count = 0

    def step(self, dt_s: float) -> float:
        if self.remaining_s > 0:
            self.remaining_s -= dt_s
            return self.offset
        if self.rate_per_s > 0 and self.rng.random() < self.rate_per_s * dt_s:
            self.count += 1
            self.remaining_s = self.duration_s - dt_s
            self.offset = float(self.rng.uniform(*self.size)) * (1 if self.rng.random() < 0.5 else -1)
            return self.offset
        return 0.0


class Plant:
    """Pump, valve, chamber and finger; see the module docstring."""

    def __init__(self, config: PlantConfig | None = None) -> None:
        self.config = c = config or PlantConfig()
        self._rng = np.random.default_rng(c.seed)
        self._pressure_glitch = _Glitch(c.pressure_glitch_per_s, c.glitch_s, c.pressure_glitch_bar, self._rng)
        self._strain_glitch = _Glitch(c.strain_glitch_per_s, c.glitch_s, c.strain_glitch_v, self._rng)
        self.t_s = 0.0
        self.pressure_bar = 0.0
        self.bending_bar = 0.0
        self.bending_rate_bar_s = 0.0
        self.ripple_bar = 0.0
        self.curvature_per_mm = 0.0
        self._strain_curvature = 0.0  # curvature as the flex sensor sees it (after its own hysteresis)
        self.duty = 0.0
        self.valve_open = False

    @property
    def glitches(self) -> dict[str, int]:
        """How many outlier glitches each modality got so far."""
        return {"pressure": self._pressure_glitch.count, "strain": self._strain_glitch.count}

    def valve_state(self, t_s: float, duty: float) -> bool:
        """The PWM output at ``t_s``: open for the first ``duty`` of each 1/pwm_hz period."""
        phase = (t_s * self.config.pwm_hz) % 1.0
        return phase < duty

    def step(self, duty: float, dt_s: float) -> PlantState:
        """Advance by ``dt_s`` with the valve driven at ``duty`` (clipped to [0, 1])."""
        if not (dt_s > 0 and math.isfinite(dt_s)):
            raise ValueError(f"dt_s must be positive, got {dt_s!r}")
        c = self.config
        duty = min(max(float(duty), 0.0), 1.0) if math.isfinite(duty) else 0.0
        self.duty = duty
        self.valve_open = self.valve_state(self.t_s, duty)
        u = 1.0 if self.valve_open else 0.0
        w = c.bending_omega_rad_s
        accel = w * w * (self.pressure_bar - self.bending_bar) - 2.0 * c.bending_damping * w * self.bending_rate_bar_s
        self.bending_rate_bar_s += accel * dt_s
        self.bending_bar += self.bending_rate_bar_s * dt_s
        dp = (c.gain_bar_per_duty * u - self.pressure_bar) / c.fill_time_constant_s \
            - c.volume_coupling * self.bending_rate_bar_s
        self.pressure_bar = max(self.pressure_bar + dp * dt_s, 0.0)
        k = math.exp(-dt_s / c.ripple_time_constant_s)
        self.ripple_bar = k * self.ripple_bar + (1 - k) * c.ripple_bar * (u - duty)
        bent = max(self.bending_bar, 0.0) * c.curvature_per_mm_per_bar
        self.curvature_per_mm = band_play(self.curvature_per_mm, bent, c.bending_hysteresis)
        self._strain_curvature = band_play(self._strain_curvature, self.curvature_per_mm, c.strain_hysteresis)
        self.t_s += dt_s
        return self.state()

    def state(self) -> PlantState:
        c = self.config
        return PlantState(t_s=self.t_s, pressure_bar=self.pressure_bar, bending_bar=self.bending_bar,
                          curvature_per_mm=self.curvature_per_mm,
                          strain_v=c.strain_offset_v + c.strain_v_mm * self._strain_curvature,
                          valve_open=self.valve_open, duty=self.duty)

    def measure(self, dt_s: float) -> tuple[float, float]:
        """The raw ADC readings ``(pressure_bar, strain_v)`` now; ``dt_s`` advances the glitch processes."""
        c = self.config
        p = self.pressure_bar + self.ripple_bar + c.pressure_noise_bar * self._rng.standard_normal()
        p += self._pressure_glitch.step(dt_s)
        p = round(p / c.pressure_resolution_bar) * c.pressure_resolution_bar
        s = self.state().strain_v + c.strain_noise_v * self._rng.standard_normal() + self._strain_glitch.step(dt_s)
        s = round(min(max(s, 0.0), 3.3) / c.strain_resolution_v) * c.strain_resolution_v
        return p, s
