"""The `ffnn` stage core: SensorFrame (raw counts) -> MarkerSet (mm), through ONNX Runtime.

A pure core, `step(message) -> message | None`, for `softtwin.bus.node.StageNode` (the node
decodes `sensors/raw`, calls `step`, publishes on `markers`). The header stamp of the sensor
sample is propagated unchanged. Frames that do not fit (wrong channel count, missing channels,
NaN) are dropped and counted in `counters`; a frame whose channels come in another order than the
model's inputs is reordered by name.

The model's metadata says what it outputs (`softtwin.model.outputs`): markers in mm are published
as they are; markers in image pixels (the 2018 network) need the camera model they were measured
with (`FfnnConfig.camera_model`), which maps them onto the bending plane in base-frame mm and
base-to-tip order, as the footage stage does with the markers it extracts. A pixel model without
a camera model is refused: publishing pixels as mm would look plausible and be wrong.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from softtwin.bus.diagnostics import CoreCounters
from softtwin.model.calibrate import marker_groups
from softtwin.model.outputs import ModelOutputs, PixelMarkers
from softtwin.model.runtime import ModelLoadError, NetworkRuntime

STAGE_NAME = "ffnn"
INPUT_STREAM = "sensors/raw"
OUTPUT_STREAM = "markers"


@dataclass(frozen=True)
class FfnnConfig:
    model_path: Path
    channel_names: tuple[str, ...]
    marker_ids: tuple[int, ...]
    dims: int = 2
    frame_id: str = "base"
    source: str = "ffnn"
    input_ranges: tuple[tuple[float, float], ...] | None = None
    range_margin: float = 0.25
    """Frames with a channel further than this fraction of its range outside it are outliers
    (a spike or a dropped channel): the network would extrapolate, so they are dropped and counted."""
    camera_model: object = None
    """The `CameraModel` a pixel model's markers are mapped to mm with (required for one, unused otherwise)."""

    @classmethod
    def from_profile(cls, profile, model_path: str | Path | None = None, **overrides) -> "FfnnConfig":
        path = Path(model_path) if model_path is not None else profile.model_path("ffnn")
        if path is None:
            raise ModelLoadError(f"profile {profile.name!r} names no ffnn model and none was given")
        return cls(model_path=path, channel_names=tuple(profile.sensors.channel_names),
                   marker_ids=tuple(range(profile.markers.count)), dims=profile.markers.dims,
                   input_ranges=tuple(profile.sensors.range_counts), **overrides)


@dataclass
class FfnnCounters(CoreCounters):
    wrong_size: int = 0
    missing_channels: int = 0
    non_finite: int = 0
    out_of_range: int = 0
    off_plane: int = 0
    """Pixel models: a predicted marker whose camera ray misses the bending plane."""
    reordered: int = 0


class SensorNetworkCore:
    """The input side shared by the network stages: channels reordered by name, bad frames counted."""

    def __init__(self, config, runtime: NetworkRuntime) -> None:
        self.config = config
        self.runtime = runtime
        self.model_channels = self.runtime.input_names or config.channel_names
        self.counters = FfnnCounters()
        self._last_names: list | tuple | None = None
        self._order: np.ndarray | None = None
        self._n_in = self.runtime.n_in
        self._lo = self._hi = None
        if config.input_ranges is not None and len(config.input_ranges) == self._n_in:
            r = np.asarray(config.input_ranges, dtype=np.float64)
            span = r[:, 1] - r[:, 0]
            self._lo = r[:, 0] - config.range_margin * span
            self._hi = r[:, 1] + config.range_margin * span

    def _channel_order(self, names) -> np.ndarray | None | bool:
        """None: same order as the model; an index array: reorder; False: channels missing."""
        if names is None or len(names) == 0 or tuple(names) == tuple(self.model_channels):
            return None
        pos = {n: i for i, n in enumerate(names)}
        try:
            return np.array([pos[n] for n in self.model_channels], dtype=np.intp)
        except KeyError:
            return False

    def accept(self, message: dict) -> np.ndarray | None:
        """The frame's counts in the model's channel order, or None (counted) if the frame does not fit."""
        c = self.counters
        c.frames += 1
        values = np.asarray(message["values"], dtype=np.float64)
        names = message.get("channel_names")
        if names is not None and names != self._last_names:
            self._order = self._channel_order(names)
            self._last_names = names
        if self._order is False:
            c.missing_channels += 1
            return None
        if self._order is not None:
            if values.shape[0] != len(names):
                c.wrong_size += 1
                return None
            values = values[self._order]
            c.reordered += 1
        if values.shape != (self._n_in,):
            c.wrong_size += 1
            return None
        if not np.isfinite(values).all():
            c.non_finite += 1
            return None
        if self._lo is not None and ((values < self._lo).any() or (values > self._hi).any()):
            c.out_of_range += 1
            return None
        return values


class FfnnCore(SensorNetworkCore):
    """`FfnnCore(profile)` (model from the profile's `[models] ffnn`), or with `model_path=` / `config=`."""

    def __init__(self, profile=None, *, model_path: str | Path | None = None, config: FfnnConfig | None = None,
                 runtime: NetworkRuntime | None = None, camera_model=None) -> None:
        if config is None:
            if profile is None:
                raise TypeError("FfnnCore needs a profile or a config")
            config = FfnnConfig.from_profile(profile, model_path, camera_model=camera_model)
        where = str(config.model_path)
        runtime = runtime or NetworkRuntime(config.model_path, n_inputs=len(config.channel_names))
        self.outputs = ModelOutputs.from_metadata(runtime.metadata, where)
        if self.outputs.kind == "pose":
            raise ModelLoadError(f"{where} is an end-to-end model (sensors -> pose parameters): it runs in the pose "
                                 "stage (`softtwin run --model` picks it)")
        model_dims = 2 if self.outputs.in_pixels else config.dims
        n_out = len(config.marker_ids) * model_dims
        if runtime.n_in != len(config.channel_names) or runtime.n_out != n_out:
            raise ModelLoadError(f"{where}: the model gives {runtime.n_out} outputs, {n_out} expected "
                                 f"({len(config.marker_ids)} markers x {model_dims})")
        groups = marker_groups(list(runtime.output_names)) if runtime.output_names else None
        if groups is not None and len(groups[0][1]) != model_dims:
            raise ModelLoadError(f"the model gives {len(groups[0][1])}-D markers, the profile expects {config.dims}-D")
        self._to_mm = None
        if self.outputs.in_pixels:
            if config.camera_model is None:
                raise ModelLoadError(f"{where} gives {self.outputs.describe()}: give --camera-model CAM.json "
                                     "(from `softtwin camera model`) to map them to mm")
            self._to_mm = PixelMarkers(self.outputs, config.camera_model, len(config.marker_ids), config.dims)
        super().__init__(config, runtime)
        self._ids = np.asarray(config.marker_ids, dtype=np.uint32)
        self._confidence = np.zeros(0, dtype=np.float32)

    def predict(self, values) -> np.ndarray:
        """Counts in the model's channel order -> flat marker coordinates (M * dims,) in base-frame mm."""
        out = self.runtime.run_one(values)
        return out if self._to_mm is None else self._to_mm(out)

    def step(self, message: dict) -> dict | None:
        values = self.accept(message)
        if values is None:
            return None
        c = self.counters
        positions = self.runtime.run_one(values)
        if self._to_mm is not None:
            positions = self._to_mm(positions)
            if not np.isfinite(positions).all():
                c.off_plane += 1
                return None
        c.out += 1
        hdr = message.get("header") or {}
        return {"header": {"stamp": hdr.get("stamp", {"sec": 0, "nanosec": 0}), "frame_id": self.config.frame_id},
                "source": self.config.source, "units": "mm", "dims": self.config.dims, "ids": self._ids,
                "positions": positions.astype(np.float64, copy=False), "confidence": self._confidence}
