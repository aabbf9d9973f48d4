"""The single-chamber (constant-curvature) finger with a flex sensor (`flex-finger`): its stages and source.

    camera/image --[curvature: CurvatureCore]--> camera/radius --+
    sensors/raw  --[state: LSTM, ONNX]-----> radius ----------+--[arc]--> armature --[skin]--> mesh

`arc` (the constant-curvature armature, ``softtwin.shape.constant_curvature``) reads the learned
model's `radius` when a state model is given, else the camera's `camera/radius`
(``PipelineConfig.curvature_input`` overrides). `skin` is the same stage as for the bellows finger
with the finger's procedural rig.
"""

from __future__ import annotations

from pathlib import Path

from softtwin.bus.node import StageSpec
from softtwin.errors import ConfigError
from softtwin.profiles import RobotProfile
from softtwin.rigs.config import PipelineConfig, camera_model_of
from softtwin.shape.constant_curvature import ArcCore
from softtwin.skin.flex_mesh import flex_rig
from softtwin.skin.rig import Rig as MeshRig
from softtwin.skin.stage import SkinConfig, SkinCore
from softtwin.sources.station import StationSource

FLEX_STAGE_NAMES = ("curvature", "state", "arc", "skin")
CURVATURE_INPUTS = ("radius", "camera/radius")


def curvature_input_of(config) -> str:
    """The stream the `arc` stage reads (see the module docstring)."""
    if config.curvature_input is not None:
        return config.curvature_input
    return "radius" if config.model_path is not None else "camera/radius"


def flex_stage_specs(config) -> dict[str, StageSpec]:
    return {
        "curvature": StageSpec("curvature", "camera/image", ("camera/radius",), in_receive_thread=False),
        "state": StageSpec("state", "sensors/raw", ("radius",)),
        "arc": StageSpec("arc", curvature_input_of(config), ("armature",)),
        "skin": StageSpec("skin", "armature", ("mesh",)),
    }


def default_flex_stages(config) -> tuple[str, ...]:
    """All stages with a state model; without one the armature follows the camera."""
    return ("curvature", "state", "arc", "skin") if config.model_path is not None else ("curvature", "arc", "skin")


def _camera_model(config):
    """--camera-model FILE (or a CameraModel): that one; none or "sim": None, the radius stage's
    default, the flex finger's virtual camera."""
    if config.camera_model is None or config.camera_model == "sim":
        return None
    return camera_model_of(config)


def make_flex_core(name: str, profile, config):
    """The pure core of one flex stage, configured from the profile."""
    if name == "arc":
        return ArcCore.from_profile(profile)
    if name == "skin":
        return SkinCore(profile, SkinConfig(config.mesh_vertices, config.mesh_rate_hz),
                        flex_mesh_rig(profile, config.mesh_vertices))
    if name == "state":
        if config.model_path is None:
            raise ConfigError("the state stage needs a model: --model state.onnx (softtwin train-lstm) or the "
                             "profile's [models] state file")
        # lazy: pulls in onnxruntime
        from softtwin.statemodel.stage import StateConfig, StateCore
        return StateCore(StateConfig(model_path=config.model_path))
    if name == "curvature":
        # lazy: pulls in cv2, skimage
        from softtwin.curvature.stage import CurvatureCore
        return CurvatureCore(camera_model=_camera_model(config))
    raise ConfigError(f"stage {name!r} does not exist for {profile.name}; its stages: {', '.join(FLEX_STAGE_NAMES)}")


def make_flex_source(session, profile, robot: str, registry, config):
    """The live source of a single-chamber robot: the pressure station (``softtwin.station``),
    emulated for `sim` (with its virtual camera unless `--camera-fps 0` or `--camera`), on a
    serial port for `serial:PORT` (frames then from `--camera device:N`); None for `none` and
    replays."""
    if config.source == "none" or config.source.startswith("replay:"):
        return None

    if config.source == "sim":
        return StationSource(session, profile, robot, registry, port=None, rate_hz=config.rate_hz,
                             camera=config.camera_fps > 0 and config.camera is None, seed=config.seed)
    if config.source.startswith("serial:") and len(config.source) > len("serial:"):
        return StationSource(session, profile, robot, registry, port=config.source[len("serial:"):],
                             rate_hz=config.rate_hz, camera=False, seed=config.seed)
    raise ConfigError(f"{profile.name}: the source must be sim (the emulated station), serial:PORT, "
                     f"replay:FILE or none, got {config.source!r}")


def flex_mesh_rig(profile: RobotProfile, vertices: int | None = None) -> MeshRig:
    return flex_rig(profile, vertices)


class FlexRig:
    kind = "single-chamber"
    stage_names = FLEX_STAGE_NAMES
    has_demo = False
    session = "station"

    def default_model(self, profile: RobotProfile) -> Path | None:
        """The state model only if it exists: without one the armature follows the camera."""
        path = profile.model_path("state")
        return path if path is not None and path.is_file() else None

    def stage_specs(self, config: PipelineConfig) -> dict[str, StageSpec]:
        return flex_stage_specs(config)

    def default_stages(self, config: PipelineConfig) -> tuple[str, ...]:
        return default_flex_stages(config)

    def make_core(self, name: str, profile: RobotProfile, config: PipelineConfig):
        return make_flex_core(name, profile, config)

    def make_source(self, session, profile: RobotProfile, robot: str, registry, config: PipelineConfig,
                    on_sim_sample=None):
        return make_flex_source(session, profile, robot, registry, config)

    def mesh_rig(self, profile: RobotProfile, vertices: int | None = None) -> MeshRig:
        return flex_mesh_rig(profile, vertices)
