"""The colour-sensor bellows finger (the 2018 actuator): sensors -> ffnn -> markers -> shape -> skin.

sensors/raw --[ffnn]--> markers --[shape]--> spline, armature --[skin]--> mesh
camera/image --[footage]--> footage/markers, footage/markers_mm
"""

from __future__ import annotations

from pathlib import Path

from softtwin.bus.node import StageSpec
from softtwin.errors import ConfigError
from softtwin.model.unit_facts import measured_marker_s_mm
from softtwin.profiles import RobotProfile
from softtwin.rigs.config import PipelineConfig, camera_model_of, given_camera_model
from softtwin.shape.stage import ShapeCore
from softtwin.skin.mesh import bellows_rig
from softtwin.skin.rig import Rig as MeshRig
from softtwin.skin.stage import SkinConfig, SkinCore
from softtwin.sources.live import SerialSource, SimSource

BELLOWS_STAGES: dict[str, StageSpec] = {
    "ffnn": StageSpec("ffnn", "sensors/raw", ("markers",)),
    "pose": StageSpec("pose", "sensors/raw", ("armature",)),
    "shape": StageSpec("shape", "markers", ("spline", "armature")),
    "skin": StageSpec("skin", "armature", ("mesh",)),
    "footage": StageSpec("footage", "camera/image", ("footage/markers", "footage/markers_mm"), in_receive_thread=False),
}
BELLOWS_DEFAULT_STAGES = ("ffnn", "shape", "skin", "footage")
"""The default chain; an end-to-end model turns ffnn + shape into pose (`pipeline.runner.stages_for_model`)."""


class BellowsRig:
    kind = "bellows"
    stage_names = tuple(BELLOWS_STAGES)
    has_demo = True
    session = "calibration"

    def default_model(self, profile: RobotProfile) -> Path | None:
        return profile.model_path("ffnn")

    def stage_specs(self, config: PipelineConfig) -> dict[str, StageSpec]:
        return BELLOWS_STAGES

    def default_stages(self, config: PipelineConfig) -> tuple[str, ...]:
        return BELLOWS_DEFAULT_STAGES

    def make_core(self, name: str, profile: RobotProfile, config: PipelineConfig):
        if name == "ffnn":
            # lazy: pulls in onnxruntime
            from softtwin.model.ffnn_stage import FfnnCore
            return FfnnCore(profile, model_path=config.model_path, camera_model=given_camera_model(config))
        if name == "pose":
            # lazy: pulls in onnxruntime
            from softtwin.model.pose_stage import PoseCore
            return PoseCore(profile, model_path=config.model_path)
        if name == "shape":
            model = config.model_path or self.default_model(profile)
            return ShapeCore(profile, marker_s_mm=measured_marker_s_mm(model, profile))
        if name == "skin":
            return SkinCore(profile, SkinConfig(config.mesh_vertices, config.mesh_rate_hz),
                            self.mesh_rig(profile, config.mesh_vertices))
        if name == "footage":
            # lazy: pulls in cv2
            from softtwin.footage.stage import FootageCore, MmConfig
            model = camera_model_of(config)
            return FootageCore(camera_model=model, mm=MmConfig.from_profile(profile) if model is not None else None)
        raise ConfigError(f"stage {name!r} does not exist for {profile.name}; its stages: {', '.join(BELLOWS_STAGES)}")

    def make_source(self, session, profile: RobotProfile, robot: str, registry, config: PipelineConfig,
                    on_sim_sample=None):
        if config.source == "sim":
            return SimSource(session, profile, robot, registry, seed=config.seed, rate_hz=config.rate_hz,
                             camera_fps=0.0 if config.camera else config.camera_fps, on_sample=on_sim_sample,
                             camera_blur_px=config.camera_blur_px, unit=config.unit)
        if config.source.startswith("serial:"):
            return SerialSource(session, profile, robot, registry, config.source[len("serial:"):],
                                rate_hz=config.rate_hz)
        return None

    def mesh_rig(self, profile: RobotProfile, vertices: int | None = None) -> MeshRig:
        return bellows_rig(profile, vertices)
