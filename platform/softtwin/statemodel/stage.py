"""The `state` stage core: `sensors/raw` SensorFrame -> `radius` Curvature, ONNX Runtime only.

The LSTM's state is kept between samples and reset where the dataset starts a new piece: a step
of the board's sample counter well beyond the usual one (more than a few lost samples, a reboot;
the rule is `dataset.is_gap`, the usual step is the one seen in training); after a reset the
runtime warms the state up on the first sample (see `runtime`). Garbage frames (missing channels,
values that do not match the names, NaN) are counted and skipped without touching the state, and
their counter value still counts as seen, so skipping one is not a gap. The header stamp of the
sensor sample is propagated. A predicted curvature below `straight_below_per_mm` is reported as
STRAIGHT (no finite radius), as the camera stage does, never as a huge radius.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from softtwin.bus.diagnostics import CoreCounters
from softtwin.errors import ConfigError
from softtwin.statemodel.dataset import STATUS_OK, STATUS_STRAIGHT, is_gap
from softtwin.statemodel.runtime import StateModelRuntime

STAGE_NAME = "state"
INPUT_STREAM = "sensors/raw"
OUTPUT_STREAM = "radius"


@dataclass(frozen=True)
class StateConfig:
    model_path: Path
    straight_below_per_mm: float = 1e-4
    """|curvature| under this (radius over 10 m) is STRAIGHT."""
    frame_id: str = "base"

    def __post_init__(self) -> None:
        if not self.straight_below_per_mm >= 0:
            raise ConfigError("straight_below_per_mm must be >= 0")


@dataclass
class StateCounters(CoreCounters):
    missing_channels: int = 0
    wrong_size: int = 0
    non_finite: int = 0
    resets: int = 0


class StateCore:
    """`StateCore(StateConfig(path))`, or with a loaded `runtime=`."""

    def __init__(self, config: StateConfig, runtime: StateModelRuntime | None = None) -> None:
        self.config = config
        self.runtime = runtime or StateModelRuntime(config.model_path)
        self.source = self.runtime.kind
        self.counters = StateCounters()
        self._names: tuple | None = None
        self._cols: list[int] | None = None
        self._last_index: int | None = None

    def _columns(self, names) -> list[int] | None:
        names = tuple(names or ())
        if names != self._names:
            self._names = names
            try:
                self._cols = [names.index(n) for n in self.runtime.input_names]
            except ValueError:
                self._cols = None
        return self._cols

    def _track_index(self, index: int) -> None:
        if self._last_index is not None and is_gap(index - self._last_index, self.runtime.usual_index_step):
            self.runtime.reset()
            self.counters.resets += 1
        self._last_index = index

    def step(self, message: dict) -> dict | None:
        c = self.counters
        c.frames += 1
        self._track_index(int(message.get("sample_index", 0)))
        cols = self._columns(message.get("channel_names"))
        if cols is None:
            c.missing_channels += 1
            return None
        values = np.asarray(message.get("values", ()), dtype=np.float64)
        if values.shape != (len(self._names),):
            c.wrong_size += 1
            return None
        x = values[cols]
        if not np.isfinite(x).all():
            c.non_finite += 1
            return None
        k = self.runtime.step(x)
        if not np.isfinite(k):
            c.non_finite += 1
            self.runtime.reset()
            return None
        c.out += 1
        straight = abs(k) < self.config.straight_below_per_mm
        hdr = message.get("header") or {}
        return {"header": {"stamp": hdr.get("stamp", {"sec": 0, "nanosec": 0}), "frame_id": self.config.frame_id},
                "source": self.source, "status": STATUS_STRAIGHT if straight else STATUS_OK,
                "radius_mm": 0.0 if straight else 1.0 / k, "curvature_per_mm": 0.0 if straight else k,
                "residual_mm": 0.0, "point_count": 0, "centre_px": np.zeros(0, dtype=np.float64)}
