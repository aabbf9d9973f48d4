"""Commanded pressure -> chamber pressure -> effective (bending) pressure.

Two deterministic stages, advanced by `step(dt_s, commanded_kpa)`:

1. First-order chamber dynamics, discretised exactly: `p += (p_cmd - p) * (1 - exp(-dt / tau))`,
   so the result does not depend on how a time span is cut into steps.
2. Rate-independent hysteresis of the bending response: a Prandtl-Ishlinskii operator, a weighted
   sum of play (backlash) operators. The play radii shrink to 0 at zero pressure
   (`r(p) = r * tanh(3 p / p_max)`), so the loops are pinched at the origin and a released
   actuator comes back straight, as an elastic bellow does.

The effective pressure is what the bending curve of `kinematics.py` sees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class PressureConfig:
    tau_s: float = 0.15
    """Time constant of the chamber pressure (valve, tubing and chamber volume)."""
    play_radii_kpa: tuple[float, ...] = (2.0, 4.0, 7.0, 10.0)
    """Half-widths of the play operators at full pressure."""
    play_weights: tuple[float, ...] = (0.2, 0.15, 0.1, 0.1)
    """Weights of the play operators; the remaining weight (1 - sum) is the elastic, lag-free part."""

    def __post_init__(self) -> None:
        if not self.tau_s > 0:
            raise ValueError("tau_s must be positive")
        if len(self.play_radii_kpa) != len(self.play_weights):
            raise ValueError("one weight per play radius")
        if any(r < 0 for r in self.play_radii_kpa) or any(w < 0 for w in self.play_weights):
            raise ValueError("play radii and weights must be >= 0")
        if sum(self.play_weights) > 1:
            raise ValueError("play weights must sum to <= 1")


class PressureModel:
    """Chamber pressure and hysteresis state of one actuator."""

    def __init__(self, max_pressure_kpa: float, config: PressureConfig | None = None) -> None:
        self.config = config or PressureConfig()
        self.max_pressure_kpa = float(max_pressure_kpa)
        self._w0 = 1.0 - sum(self.config.play_weights)
        self._radii_weights = tuple(zip(self.config.play_radii_kpa, self.config.play_weights))
        self.reset()

    def reset(self, pressure_kpa: float = 0.0) -> None:
        """At rest at `pressure_kpa` reached from below (on the rising branch)."""
        p = self._clip(pressure_kpa)
        self.chamber_kpa = p
        scale = self._radius_scale(p)
        self._plays = [max(p - r * scale, 0.0) for r in self.config.play_radii_kpa]
        self.commanded_kpa = p

    def _clip(self, p: float) -> float:
        return min(max(float(p), 0.0), self.max_pressure_kpa)

    def _radius_scale(self, p: float) -> float:
        return math.tanh(3.0 * p / self.max_pressure_kpa)

    @property
    def effective_kpa(self) -> float:
        """The hysteretic pressure that drives the bending (0 .. max_pressure_kpa)."""
        return self._w0 * self.chamber_kpa + sum(w * y for w, y in zip(self.config.play_weights, self._plays))

    def step(self, dt_s: float, commanded_kpa: float) -> tuple[float, float]:
        """Advance by `dt_s`; returns (chamber, effective) pressure in kPa."""
        if dt_s < 0:
            raise ValueError("dt_s must be >= 0")
        target = self._clip(commanded_kpa)
        self.commanded_kpa = target
        a = -math.expm1(-dt_s / self.config.tau_s)
        p = self.chamber_kpa + (target - self.chamber_kpa) * a
        self.chamber_kpa = p
        # the play operators are rate independent: a monotone chamber path between two steps
        # (the exact first-order response is monotone) gives the same result as the end point
        scale = math.tanh(3.0 * p / self.max_pressure_kpa)
        plays = self._plays
        played = 0.0      # the sum in `effective_kpa`, in its order
        for i, (r, w) in enumerate(self._radii_weights):
            rr = r * scale
            y = plays[i] = min(max(plays[i], p - rr), p + rr)
            played += w * y
        return p, self._w0 * p + played
