"""What a rig plug-in says about its kind of robot; the runner, the CLI and the viewers only ask it."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Protocol

from softtwin.bus.node import StageSpec
from softtwin.profiles import RobotProfile
from softtwin.skin.rig import Rig as MeshRig

if TYPE_CHECKING:
    from softtwin.rigs.config import PipelineConfig


class Rig(Protocol):
    """One kind of robot: its stages, how each core is built, its live source and its mesh rig."""

    kind: str
    """The profile's `[actuator] kind` this rig serves."""
    stage_names: tuple[str, ...]
    has_demo: bool
    session: str
    """What `softtwin session` records for this kind: "calibration" (set points held until the sensors
    settle, camera footage for labels) or "station" (the pressure station's reference sequence at 10 Hz)."""
    """Whether `softtwin demo` (virtual actuator, calibrated network, recorded) exists for this kind."""

    def default_model(self, profile: RobotProfile) -> Path | None:
        """The model file `softtwin run` uses without `--model` (None: the rig runs without one)."""

    def stage_specs(self, config: PipelineConfig) -> dict[str, StageSpec]:
        """The stages by name, with the streams each reads and writes (they may depend on the config)."""

    def default_stages(self, config: PipelineConfig) -> tuple[str, ...]:
        """What `softtwin run` runs when no `--stages` is given."""

    def make_core(self, name: str, profile: RobotProfile, config: PipelineConfig):
        """The pure core of stage `name`, configured from the profile."""

    def make_source(self, session, profile: RobotProfile, robot: str, registry, config: PipelineConfig,
                    on_sim_sample=None):
        """The live source that publishes this robot's sensors (None for `none` and replays)."""

    def mesh_rig(self, profile: RobotProfile, vertices: int | None = None) -> MeshRig:
        """The skinned mesh the skin stage, the recorder's attachment and the gateway's glb use."""
