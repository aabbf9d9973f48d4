"""Reference-pressure sequences for a session (pure, seeded).

``pseudo-random``: an amplitude-modulated pseudo-random sequence (APRBS, the usual excitation for
identifying a nonlinear system): levels drawn uniformly in ``[low_bar, high_bar]``, each held for a
time drawn uniformly in ``hold_s``, so the recording covers the whole range at many speeds and both
directions (the hysteresis needs both). ``steps``: a staircase up to ``high_bar`` and back down,
``step_hold_s`` per level, repeated: clean loading/unloading branches for the hysteresis loops.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np

from softtwin.errors import ConfigError

KINDS = ("pseudo-random", "steps")


@dataclass(frozen=True)
class ReferenceConfig:
    kind: str = "pseudo-random"
    low_bar: float = 0.0
    high_bar: float = 1.5
    hold_s: tuple[float, float] = (2.0, 8.0)
    step_hold_s: float = 8.0
    steps: int = 5
    seed: int = 0

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ConfigError(f"inputs must be one of {', '.join(KINDS)}, got {self.kind!r}")
        if not (math.isfinite(self.low_bar) and math.isfinite(self.high_bar) and 0 <= self.low_bar < self.high_bar):
            raise ConfigError(f"need 0 <= low_bar < high_bar, got {self.low_bar}, {self.high_bar}")
        lo, hi = self.hold_s
        if not 0 < lo <= hi:
            raise ConfigError(f"hold_s must be (min, max) with 0 < min <= max, got {self.hold_s}")
        if not self.step_hold_s > 0 or self.steps < 1:
            raise ConfigError("step_hold_s must be positive and steps at least 1")


class ReferenceSequence:
    """``at(t_s)``: the reference (bar) at ``t_s`` seconds since the session started."""

    def __init__(self, config: ReferenceConfig | None = None) -> None:
        self.config = config or ReferenceConfig()
        self._starts: list[float] = [0.0]
        self._levels: list[float] = []
        self._rng = np.random.default_rng(self.config.seed)
        self._staircase = self._make_staircase()

    def _make_staircase(self) -> list[float]:
        c = self.config
        up = [c.low_bar + (c.high_bar - c.low_bar) * i / c.steps for i in range(c.steps + 1)]
        return up + up[-2:0:-1]

    def _extend(self, t_s: float) -> None:
        c = self.config
        while self._starts[-1] <= t_s:
            if c.kind == "steps":
                level = self._staircase[len(self._levels) % len(self._staircase)]
                hold = c.step_hold_s
            else:
                level = float(self._rng.uniform(c.low_bar, c.high_bar))
                hold = float(self._rng.uniform(*c.hold_s))
            self._levels.append(round(level, 3))
            self._starts.append(self._starts[-1] + hold)

    def at(self, t_s: float) -> float:
        if t_s < 0 or not math.isfinite(t_s):
            raise ValueError(f"t_s must be >= 0, got {t_s!r}")
        self._extend(t_s)
        return self._levels[bisect.bisect_right(self._starts, t_s) - 1]
