"""What silicone and light do to the colour sensors' counts, beyond the bend they are meant to read.

Each effect has a switch and a magnitude (the reasoning behind the defaults is in docs/sim.md):

- material lag: the colour patch is moulded silicone, so the deformation it shows lags the bellow's.
  Rate-dependent hysteresis is a fast viscous part (`viscous_fraction` of the bend followed with
  `viscous_tau_s`), creep a slow part (`creep_fraction`, `creep_tau_s`): a step in bend shows
  (1 - a_v - a_c) at once and the rest over the time constants; a cycle shows a loop whose width
  grows with the rate.
- temperature: the LED heats the board after power-up (`warmup_c` with `warmup_tau_s`) and the room
  wanders (an Ornstein-Uhlenbeck process of SD `wander_c`, `wander_tau_s`); every channel's count is
  scaled by (1 + coeff_c (T - T0)), `temperature_coeff_per_c` per channel. The network does not see T.
- ambient light leak: one sensor of the unit (chosen by the unit seed) sees room light through a
  thin wall: `leak_counts` on the clear channel (RGB in `leak_rgbc` proportions) times a light
  level in [0, 1] that wanders slowly and sometimes switches (lights, shadows).
- saturation: the ADC full scale of the integration time (`full_scale_counts`), approached with a
  soft knee from `knee_fraction` of it (the photodiode's response flattens before the hard clip).
- a dead sensor: at `death_at_s` one sensor (`death_sensor`, -1: chosen by the unit seed) stops:
  "zero" reads 0 on every channel (a lost I2C device), "stuck" repeats its last reading.

`SensorEffects` holds the state (time, lag filters, temperature, light level); `material` and
`optical` take the elapsed time, so one call per reading works at 100 Hz and for a dataset
configuration held for `settle_s` alike. All randomness comes from the run's generator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SensorEffectsConfig:
    material_lag: bool = True
    viscous_fraction: float = 0.05
    viscous_tau_s: float = 0.3
    creep_fraction: float = 0.03
    creep_tau_s: float = 20.0
    temperature: bool = True
    ambient_c: float = 23.0
    """T0: the temperature the counts are nominal at (room temperature at power-up)."""
    warmup_c: float = 4.0
    warmup_tau_s: float = 600.0
    wander_c: float = 0.7
    wander_tau_s: float = 300.0
    temperature_coeff_per_c: tuple[float, ...] = (-0.0025, -0.0035, -0.0045, -0.0035)
    """Relative count change per degree C of each channel (R, G, B, C): the white LED's output."""
    light_leak: bool = True
    leak_counts: float = 150.0
    leak_rgbc: tuple[float, ...] = (0.3, 0.35, 0.3, 1.0)
    leak_tau_s: float = 60.0
    leak_switch_per_s: float = 1.0 / 120.0
    """Rate of sudden light changes (a lamp switched, a person's shadow)."""
    saturation: bool = True
    full_scale_counts: float = 10240.0
    """ADC full scale at 24 ms integration (ATIME 0xF6: 10 cycles x 1024 counts)."""
    knee_fraction: float = 0.9
    death: bool = False
    death_at_s: float = 300.0
    death_sensor: int = -1
    death_mode: str = "zero"

    def __post_init__(self) -> None:
        if self.death_mode not in ("zero", "stuck"):
            raise ValueError("death_mode must be 'zero' or 'stuck'")
        if self.viscous_fraction + self.creep_fraction > 1 or min(self.viscous_fraction, self.creep_fraction) < 0:
            raise ValueError("lag fractions must be >= 0 and sum to <= 1")
        if min(self.viscous_tau_s, self.creep_tau_s, self.warmup_tau_s, self.wander_tau_s, self.leak_tau_s) <= 0:
            raise ValueError("time constants must be positive")
        if not 0 < self.knee_fraction < 1:
            raise ValueError("knee_fraction must be in (0, 1)")

    @classmethod
    def off(cls) -> "SensorEffectsConfig":
        """Every effect switched off: counts depend on the bend alone (the first simulator)."""
        return cls(material_lag=False, temperature=False, light_leak=False, saturation=False, death=False)


class SensorEffects:
    """The state of the effects of one unit's sensors over one session."""

    def __init__(self, config: SensorEffectsConfig, n_sensors: int, n_channels: int, unit_seed: int,
                 rng: np.random.Generator) -> None:
        self.config = c = config
        self.n_sensors, self.n_channels = n_sensors, n_channels
        self.rng = rng
        unit = np.random.default_rng([int(unit_seed), 0x1EA4])
        self.leak_sensor = int(unit.integers(n_sensors))
        self.death_sensor = int(unit.integers(n_sensors)) if c.death_sensor < 0 else int(c.death_sensor)
        coeff = list(c.temperature_coeff_per_c)
        self._coeff = [coeff[k % len(coeff)] for k in range(n_channels)]
        leak = list(c.leak_rgbc)
        self._leak = [c.leak_counts * leak[k % len(leak)] for k in range(n_channels)]
        self.t_s = 0.0
        self._fast: list[float] | None = None
        self._slow: list[float] | None = None
        self.wander_c = float(rng.normal(0.0, c.wander_c)) if c.temperature else 0.0
        self.light = float(rng.uniform(0.2, 1.0)) if c.light_leak else 0.0
        self._light_target = self.light
        self._last: list[float] | None = None

    @property
    def temperature_c(self) -> float:
        c = self.config
        if not c.temperature:
            return c.ambient_c
        return c.ambient_c + c.warmup_c * -math.expm1(-self.t_s / c.warmup_tau_s) + self.wander_c

    @property
    def dead(self) -> bool:
        return self.config.death and self.t_s >= self.config.death_at_s

    def advance(self, dt_s: float) -> None:
        """Move the slow states (time, temperature wander, light level) on by `dt_s`."""
        c = self.config
        self.t_s += dt_s
        if c.temperature and c.wander_c > 0:
            a = math.exp(-dt_s / c.wander_tau_s)
            self.wander_c = a * self.wander_c + c.wander_c * math.sqrt(1 - a * a) * float(self.rng.standard_normal())
        if c.light_leak:
            if self.rng.random() < -math.expm1(-dt_s * c.leak_switch_per_s):
                self._light_target = float(self.rng.uniform(0.0, 1.0))
            a = math.exp(-dt_s / c.leak_tau_s)
            self.light = self._light_target + (self.light - self._light_target) * a

    def material(self, u: list[float], dt_s: float) -> list[float]:
        """Local bend per sensor -> the bend the silicone patch shows (lagging parts filtered)."""
        c = self.config
        if not c.material_lag:
            return u
        if self._fast is None:
            self._fast, self._slow = list(u), list(u)
        af = -math.expm1(-dt_s / c.viscous_tau_s)
        ac = -math.expm1(-dt_s / c.creep_tau_s)
        w0 = 1.0 - c.viscous_fraction - c.creep_fraction
        out = []
        for i, v in enumerate(u):
            f = self._fast[i] = self._fast[i] + (v - self._fast[i]) * af
            s = self._slow[i] = self._slow[i] + (v - self._slow[i]) * ac
            out.append(w0 * v + c.viscous_fraction * f + c.creep_fraction * s)
        return out

    def optical(self, mean: list[float]) -> list[float]:
        """Noise-free counts (sensor-major) -> with the temperature gain and the light leak."""
        c = self.config
        out = mean
        if c.temperature:
            dt = self.temperature_c - c.ambient_c
            nc = self.n_channels
            out = [m * (1.0 + self._coeff[j % nc] * dt) for j, m in enumerate(out)]
        if c.light_leak and self.light > 0:
            out = list(out)
            base = self.leak_sensor * self.n_channels
            for k in range(self.n_channels):
                out[base + k] += self._leak[k] * self.light
        return out

    def adc(self, counts: list[float]) -> list[float]:
        """Noisy counts -> what the ADC reports: the soft knee and full scale, and a dead sensor."""
        c = self.config
        out = counts
        if c.saturation:
            fs = c.full_scale_counts
            knee = c.knee_fraction * fs
            span = fs - knee
            out = [v if v <= knee else knee + span * math.tanh((v - knee) / span) for v in out]
        if c.death:
            if self.dead:
                out = list(out)
                base = self.death_sensor * self.n_channels
                for k in range(self.n_channels):
                    out[base + k] = 0.0 if c.death_mode == "zero" or self._last is None else self._last[base + k]
            else:
                self._last = list(out)
        return out
