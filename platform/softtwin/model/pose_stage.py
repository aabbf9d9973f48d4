"""The `pose` stage core: SensorFrame (raw counts) -> ArmaturePose, through the end-to-end network.

The paper's holistic variant: one network from the sensor counts straight to the free pose
parameters (`softtwin calibrate --end-to-end`), then forward kinematics of the chain to the bone
poses (`ArmatureSolver.pose_from_free`), skipping markers and spline. `softtwin run --model e2e.onnx`
picks this stage from the model's metadata (`softtwin.output.kind = pose`).

The network's parameters are in the convention its metadata names (`softtwin.model.outputs`):

- `bellow_bend_rad`: the bend of each bellow (what the virtual actuator's datasets hold, one per
  bellow). The absolute angle of a bone at rest arc length s is the sum of the bends before it, a
  bellow that s lies inside counted in proportion (constant curvature along a bellow);
- `bone_angle_rad`: the shape stage's free parameters themselves (`PoseLayout.free_names`).

Inputs go through the same checks as the ffnn stage (channels reordered by name, frames that are
short, NaN or far out of range dropped and counted).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from softtwin.model.ffnn_stage import SensorNetworkCore
from softtwin.model.outputs import ModelOutputs
from softtwin.model.runtime import ModelLoadError, NetworkRuntime
from softtwin.shape import ArmatureSolver

STAGE_NAME = "pose"
INPUT_STREAM = "sensors/raw"
OUTPUT_STREAM = "armature"


@dataclass(frozen=True)
class PoseConfig:
    model_path: Path
    channel_names: tuple[str, ...]
    frame_id: str = "base"
    input_ranges: tuple[tuple[float, float], ...] | None = None
    range_margin: float = 0.25
    """As `FfnnConfig.range_margin`: frames this far outside a channel's range are dropped."""

    @classmethod
    def from_profile(cls, profile, model_path: str | Path | None = None, **overrides) -> "PoseConfig":
        path = Path(model_path) if model_path is not None else profile.model_path("ffnn")
        if path is None:
            raise ModelLoadError(f"profile {profile.name!r} names no model and none was given")
        return cls(model_path=path, channel_names=tuple(profile.sensors.channel_names),
                   input_ranges=tuple(profile.sensors.range_counts), **overrides)


def bend_to_angle_matrix(free_bone_rest_s_mm, base_length_mm: float, pitch_mm: float, bellows: int) -> np.ndarray:
    """(F, bellows) matrix W with absolute bone angles = W @ bellow bends: W[f, k] is the part of bellow k
    (from base_length + k * pitch, `pitch` long) that lies before free bone f."""
    s = np.asarray(free_bone_rest_s_mm, dtype=np.float64)[:, None]
    start = base_length_mm + pitch_mm * np.arange(bellows)[None, :]
    return np.clip((s - start) / pitch_mm, 0.0, 1.0)


class PoseCore(SensorNetworkCore):
    """`PoseCore(profile, model_path=...)`: the end-to-end network and the forward kinematics of the profile."""

    outputs = (OUTPUT_STREAM,)

    def __init__(self, profile, *, model_path: str | Path | None = None, config: PoseConfig | None = None,
                 runtime: NetworkRuntime | None = None) -> None:
        config = config or PoseConfig.from_profile(profile, model_path)
        where = str(config.model_path)
        runtime = runtime or NetworkRuntime(config.model_path, n_inputs=len(config.channel_names))
        self.model_outputs = ModelOutputs.from_metadata(runtime.metadata, where)
        if self.model_outputs.kind != "pose":
            raise ModelLoadError(f"{where} gives {self.model_outputs.describe()}, not pose parameters: it runs in the "
                                 "ffnn stage")
        self.profile = profile
        self.shape = ArmatureSolver(profile)
        layout = self.shape.layout
        self.layout = layout
        n_free = len(layout.free_names)
        if self.model_outputs.pose_convention == "bellow_bend_rad":
            if profile.actuator.kind != "bellows" or not layout.planar:
                raise ModelLoadError(f"{where}: bellow bends need a planar bellows profile, {profile.name} is not one")
            act = profile.actuator
            if runtime.n_out != act.bellows:
                raise ModelLoadError(f"{where}: the model gives {runtime.n_out} bellow bends, {profile.name} has "
                                     f"{act.bellows} bellows")
            rest_s = [profile.bones[b].rest_s_mm for b in layout.free_bones]
            self._to_free = bend_to_angle_matrix(rest_s, act.base_length_mm, act.bellow_pitch_mm, act.bellows)
        else:
            if runtime.n_out != n_free:
                raise ModelLoadError(f"{where}: the model gives {runtime.n_out} bone angles, {profile.name} has "
                                     f"{n_free} free pose parameters ({', '.join(layout.free_names)})")
            self._to_free = None
        super().__init__(config, runtime)
        self._names = list(layout.parameter_names)
        self._free_idx = np.asarray(layout.free_indices, dtype=np.uint32)
        self._bone_names = profile.bone_names
        self._parents = profile.parent_indices

    def free_parameters(self, network_outputs) -> np.ndarray:
        """The network's outputs as the shape stage's free parameters (absolute bone angles)."""
        y = np.asarray(network_outputs, dtype=np.float64)
        return y if self._to_free is None else self._to_free @ y

    def step(self, message: dict) -> dict | None:
        values = self.accept(message)
        if values is None:
            return None
        free = self.free_parameters(self.runtime.run_one(values))
        positions, quaternions = self.shape.pose_from_free(free)
        if not (np.isfinite(positions).all() and np.isfinite(quaternions).all()):
            self.counters.non_finite += 1
            return None
        self.counters.out += 1
        hdr = message.get("header") or {}
        return {"header": {"stamp": hdr.get("stamp", {"sec": 0, "nanosec": 0}), "frame_id": self.config.frame_id},
                "bone_names": self._bone_names, "parent_indices": self._parents, "relative_to_parent": False,
                "positions_mm": positions, "orientations_xyzw": quaternions, "parameter_names": self._names,
                "parameters": self.layout.pack(positions, quaternions, free), "free_parameter_indices": self._free_idx}
