"""Calibration configurations of the bellows rig and when one has settled (pure, seeded).

A configuration is one pair of set points of the 2018 actuator board: ``P`` (pressure, board
units 55-90) and ``A`` (obstacle servo, degrees 0-120). ``pseudo-random`` draws both uniformly
(the angle from the allowed bands), like the paper's 1000 random configurations; ``steps`` walks
a pressure staircase up and down at each angle of a grid over the bands (clean loading and
unloading branches for the hysteresis). Angle bands let an evaluation session use obstacle
positions the calibration never saw.

:class:`SettleDetector` says when the sensors stopped moving: the colour counts carry shot noise
of a few per cent of their range per frame, so it compares the means of the two halves of a
window of frames (RMS over channels, in fractions of each channel's range) instead of two frames.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from softtwin.acquisition.actuator_board import ANGLE_RANGE, PRESSURE_RANGE
from softtwin.errors import ConfigError

KINDS = ("pseudo-random", "steps")


def parse_bands(text: str) -> tuple[tuple[int, int], ...]:
    """``"0-35,50-70"`` -> ((0, 35), (50, 70)); each band inside the servo's 0-120 degrees."""
    bands = []
    for part in (p.strip() for p in text.split(",")):
        lo, sep, hi = part.partition("-")
        try:
            band = (int(lo), int(hi)) if sep else (int(lo), int(lo))
        except ValueError:
            raise ConfigError(f"angle band {part!r} is not LO-HI in whole degrees") from None
        if not ANGLE_RANGE[0] <= band[0] <= band[1] <= ANGLE_RANGE[1]:
            raise ConfigError(f"angle band {part!r} must lie within {ANGLE_RANGE[0]}-{ANGLE_RANGE[1]} degrees")
        bands.append(band)
    if not bands:
        raise ConfigError("no angle band given")
    return tuple(bands)


@dataclass(frozen=True)
class Configuration:
    index: int
    pressure: int
    """Board units (55-90)."""
    angle_deg: int


@dataclass(frozen=True)
class PlanConfig:
    kind: str = "pseudo-random"
    count: int = 1000
    pressure_range: tuple[int, int] = PRESSURE_RANGE
    angle_bands: tuple[tuple[int, int], ...] = (ANGLE_RANGE,)
    steps: int = 5
    seed: int = 0

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ConfigError(f"inputs must be one of {', '.join(KINDS)}, got {self.kind!r}")
        if not 1 <= self.count <= 1_000_000:
            raise ConfigError(f"--configurations must be 1..1000000, got {self.count}")
        lo, hi = self.pressure_range
        if not PRESSURE_RANGE[0] <= lo < hi <= PRESSURE_RANGE[1]:
            raise ConfigError(f"the pressure range must lie within {PRESSURE_RANGE[0]}-{PRESSURE_RANGE[1]}, "
                             f"got {lo}-{hi}")
        if self.steps < 1:
            raise ConfigError("steps must be at least 1")


def plan(config: PlanConfig) -> list[Configuration]:
    """The configurations of a session, in order."""
    rng = np.random.default_rng(np.random.SeedSequence([int(config.seed), 0xCF6]))
    lo, hi = config.pressure_range
    angles = [a for b0, b1 in config.angle_bands for a in range(b0, b1 + 1)]
    if config.kind == "pseudo-random":
        ps = rng.integers(lo, hi + 1, size=config.count)
        an = rng.choice(np.asarray(angles), size=config.count)
        return [Configuration(i, int(p), int(a)) for i, (p, a) in enumerate(zip(ps, an))]
    up = [int(round(lo + (hi - lo) * i / config.steps)) for i in range(config.steps + 1)]
    stair = up + up[-2:0:-1]
    n_angles = max(1, math.ceil(config.count / len(stair)))
    grid = [angles[int(round(j * (len(angles) - 1) / max(1, n_angles - 1)))] for j in range(n_angles)]
    return [Configuration(i, stair[i % len(stair)], grid[i // len(stair)]) for i in range(config.count)]


@dataclass(frozen=True)
class SettleConfig:
    window: int = 6
    """Frames compared: the mean of the newer half against the mean of the older half."""
    tolerance: float = 0.015
    """RMS over channels of that change, as a fraction of each channel's range."""
    min_s: float = 0.3
    max_s: float = 3.0
    hold_s: float = 0.4
    """Recorded after settling, still at this configuration (the frames that make good labels)."""

    def __post_init__(self) -> None:
        if self.window < 2 or self.window % 2:
            raise ConfigError("the settle window must be an even number of frames >= 2")
        if not (self.tolerance > 0 and 0 <= self.min_s <= self.max_s and self.hold_s >= 0):
            raise ConfigError("need tolerance > 0, 0 <= min_s <= max_s and hold_s >= 0")


class SettleDetector:
    def __init__(self, ranges, config: SettleConfig | None = None) -> None:
        r = np.asarray(ranges, dtype=np.float64)
        self.span = np.maximum(r[:, 1] - r[:, 0], 1e-9)
        self.config = config or SettleConfig()
        self._frames: deque[np.ndarray] = deque(maxlen=self.config.window)

    def reset(self) -> None:
        self._frames.clear()

    def update(self, counts) -> float:
        """Add a frame; the change measure (inf until the window is full)."""
        self._frames.append(np.asarray(counts, dtype=np.float64) / self.span)
        if len(self._frames) < self.config.window:
            return math.inf
        f = np.asarray(self._frames)
        h = len(f) // 2
        return float(np.sqrt(np.mean((f[h:].mean(axis=0) - f[:h].mean(axis=0)) ** 2)))

    def settled(self, change: float) -> bool:
        return change < self.config.tolerance
