"""External forces on the actuator: a tip load, a pinch at one point, a push spread over a stretch.

A `Load` is a set of dead forces (fixed direction in the base frame, newtons) at arc lengths of the
inextensible layer. `sample_load` draws one at random from `LoadConfig`, pointing roughly across
the body (a push from either side) with a tilt, so that the same bellow angles can be reached with
different curvature distributions: the shapes of a loaded actuator form a family of several
dimensions, not the one-parameter family of free bending.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Load:
    """Dead point forces: `s_mm[j]` arc length, `force_n[j]` (fx, fy) in the base frame."""

    kind: str
    s_mm: tuple[float, ...]
    force_n: tuple[tuple[float, float], ...]

    def __post_init__(self) -> None:
        if self.kind not in ("tip", "pinch", "push"):
            raise ValueError("load kind must be 'tip', 'pinch' or 'push'")
        if len(self.s_mm) != len(self.force_n) or not self.s_mm:
            raise ValueError("a load needs one force per arc length")

    @property
    def total_n(self) -> float:
        """Magnitude of the resultant force."""
        fx = sum(f[0] for f in self.force_n)
        fy = sum(f[1] for f in self.force_n)
        return math.hypot(fx, fy)

    def scaled(self, factor: float) -> "Load":
        """The same load with every force times `factor` (ramping a load in and out)."""
        return Load(self.kind, self.s_mm, tuple((fx * factor, fy * factor) for fx, fy in self.force_n))


@dataclass(frozen=True)
class LoadConfig:
    tip_fraction: float = 0.4
    """Share of tip loads among random loads (the rest split evenly between pinch and push)."""
    max_force_n: float = 0.35
    """Random loads have a resultant uniform in [0, max]: a light touch by a finger or an object,
    about a third of the blocked tip force of the actuator at full pressure (see docs/sim.md)."""
    tilt_rad: float = 0.5
    """Random deviation of the force from the local normal of the layer."""
    push_length_mm: tuple[float, float] = (10.0, 30.0)
    """Length of the stretch a distributed push acts on."""
    push_points: int = 6


def sample_load(rng: np.random.Generator, start_mm: float, end_mm: float, headings_at, config: LoadConfig
                ) -> Load:
    """A random load on the stretch [start_mm, end_mm] (the flexible part and the tip).
    `headings_at(s_mm array) -> headings_rad` gives the layer's current direction, so that forces
    point across the body."""
    c = config
    u = rng.random()
    magnitude = float(rng.uniform(0.0, c.max_force_n))
    side = 1.0 if rng.random() < 0.5 else -1.0
    tilt = float(rng.uniform(-c.tilt_rad, c.tilt_rad))
    if u < c.tip_fraction:
        kind, s = "tip", np.array([end_mm])
    elif u < c.tip_fraction + 0.5 * (1.0 - c.tip_fraction):
        kind, s = "pinch", np.array([float(rng.uniform(start_mm + 0.3 * (end_mm - start_mm), end_mm))])
    else:
        length = float(rng.uniform(*c.push_length_mm))
        a = float(rng.uniform(start_mm, max(end_mm - length, start_mm)))
        kind, s = "push", np.linspace(a, min(a + length, end_mm), c.push_points)
    head = np.asarray(headings_at(s), dtype=np.float64) + side * math.pi / 2 + tilt
    per = magnitude / len(s)
    forces = tuple((per * math.cos(h), per * math.sin(h)) for h in head.tolist())
    return Load(kind, tuple(float(v) for v in s), forces)
