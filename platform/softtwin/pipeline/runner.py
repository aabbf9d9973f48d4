"""Wiring: a source and the stage nodes for one robot, in one process or one stage per process.

The same keys either way, so `softtwin run` (all in one) and several
`softtwin stage NAME` processes are interchangeable on the bus. The stages depend on the kind of
robot: `STAGES` for the bellows finger, `softtwin.pipeline.flex` for a single-chamber robot
(`stage_specs`, `default_stages`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from softtwin import keys
from softtwin.bus.node import StageNode, StageSpec
from softtwin.bus.publisher import LatchedPublisher
from softtwin.msgs import header
from softtwin.pipeline.flex import (CURVATURE_INPUTS, FLEX_STAGE_NAMES, default_flex_stages, flex_stage_specs,
                                   make_flex_core, make_flex_source)
from softtwin.profiles import RobotProfile
from softtwin.viz import core as viz_core

STAGES: dict[str, StageSpec] = {
    "ffnn": StageSpec("ffnn", "sensors/raw", ("markers",)),
    "shape": StageSpec("shape", "markers", ("spline", "armature")),
    "skin": StageSpec("skin", "armature", ("mesh",)),
    "footage": StageSpec("footage", "camera/image", ("footage/markers", "footage/markers_mm"), in_receive_thread=False),
}
# Every rig has an armature, so every rig has the viz stage, added here rather than by each rig; it
# steps off the chain's thread.
VIZ_SPEC = StageSpec("viz", viz_core.DRIVER, viz_core.OUTPUTS, in_receive_thread=False,
                     side_inputs=viz_core.SIDE_INPUTS)
ALL_STAGE_NAMES = tuple(dict.fromkeys((*STAGES, *FLEX_STAGE_NAMES, "viz")))


@dataclass(frozen=True)
class PipelineConfig:
    """What to run for one robot."""

    source: str = "sim"
    model_path: Path | None = None
    mesh_vertices: int = 100_000
    mesh_rate_hz: float = 30.0
    camera_fps: float = 30.0
    seed: int = 0
    rate_hz: float | None = None
    stages: tuple[str, ...] = ("ffnn", "shape", "skin")
    camera_model: object = None
    """For the footage stage: "sim" (the virtual camera), a camera model JSON file, a CameraModel
    (e.g. the one recorded with a replayed session), or None: the
    virtual camera's model with the sim source (and no --camera), else markers in pixels only."""
    camera: str | None = None
    """A real camera instead of the virtual one: "device:N" or "video:FILE" (see CameraSource)."""
    curvature_input: str | None = None
    """Single-chamber robots: the stream the `arc` stage reads, "radius" (the state model's) or
    "camera/radius"; None: "radius" when a model is given, else "camera/radius"."""
    viz_rate_hz: float = 30.0
    """The viz stage's rate (MarkerArray and TF for Foxglove and RViz), in sensor time."""

    def __post_init__(self) -> None:
        if not (self.source in ("sim", "none") or self.source.startswith(("serial:", "replay:"))):
            raise ValueError(f"--source must be sim, serial:PORT or replay:FILE, got {self.source!r}")
        unknown = set(self.stages) - set(ALL_STAGE_NAMES)
        if unknown:
            raise ValueError(f"unknown stage(s) {', '.join(sorted(unknown))}; stages: {', '.join(ALL_STAGE_NAMES)}")
        if self.curvature_input not in (None, *CURVATURE_INPUTS):
            raise ValueError(f"the arc stage reads {' or '.join(CURVATURE_INPUTS)}, got {self.curvature_input!r}")
        if self.rate_hz is not None and self.rate_hz <= 0:
            raise ValueError("rate must be positive")
        if self.camera is not None and not self.camera.startswith(("device:", "video:")):
            raise ValueError(f"--camera must be device:N or video:FILE, got {self.camera!r}")
        if not self.viz_rate_hz > 0:
            raise ValueError("the viz rate must be positive")


def stage_specs(profile: RobotProfile, config: PipelineConfig) -> dict[str, StageSpec]:
    """The stages this kind of robot has, by name."""
    return {**(flex_stage_specs(config) if profile.is_constant_curvature else STAGES), "viz": VIZ_SPEC}


def default_stages(profile: RobotProfile, config: PipelineConfig) -> tuple[str, ...]:
    """What `softtwin run` runs for this robot."""
    return (*(default_flex_stages(config) if profile.is_constant_curvature else tuple(STAGES)), "viz")


def make_core(name: str, profile: RobotProfile, config: PipelineConfig, robot: str | None = None):
    """The pure core of a stage, configured from the profile (`robot`, default the profile's id,
    names the viz stage's frames)."""
    if name == "viz":
        from softtwin.viz.core import VizConfig, VizCore
        return VizCore.from_profile(profile, VizConfig(robot=robot or profile.robot_id, rate_hz=config.viz_rate_hz))
    if profile.is_constant_curvature:
        return make_flex_core(name, profile, config)
    if name not in STAGES:
        raise ValueError(f"stage {name!r} does not exist for {profile.name}; its stages: {', '.join(STAGES)}")
    if name == "ffnn":
        from softtwin.model.ffnn_stage import FfnnCore
        return FfnnCore(profile, model_path=config.model_path)
    if name == "shape":
        from softtwin.pipeline.cores import ShapeStageCore
        return ShapeStageCore(profile)
    if name == "skin":
        from softtwin.pipeline.cores import SkinConfig, SkinStageCore
        return SkinStageCore(profile, SkinConfig(config.mesh_vertices, config.mesh_rate_hz))
    if name == "footage":
        from softtwin.footage.stage import FootageCore, MmConfig
        model = camera_model_of(config)
        return FootageCore(camera_model=model, mm=MmConfig.from_profile(profile) if model is not None else None)
    raise ValueError(f"unknown stage {name!r}")


def camera_model_of(config: PipelineConfig):
    """The camera model the footage stage maps pixels to mm with (None: pixels only)."""
    from softtwin.camera.model import CameraModel

    if isinstance(config.camera_model, CameraModel):
        return config.camera_model
    if config.camera_model == "sim" or (config.camera_model is None and config.source == "sim"
                                        and config.camera is None):
        return CameraModel.for_sim()
    if config.camera_model is None:
        return None
    return CameraModel.load(config.camera_model)


class Pipeline:
    """A source (optional) and stage nodes for one robot on one session."""

    def __init__(self, session, profile: RobotProfile, robot: str, registry, config: PipelineConfig,
                 on_sim_sample=None) -> None:
        self.profile = profile
        self.robot = robot
        self.config = config
        self.nodes: list[StageNode] = []
        self.cores: dict[str, object] = {}
        self._latched: list[LatchedPublisher] = []
        self.source = None
        self.camera_source = None
        self.camera_model = None
        try:
            self._build(session, registry, on_sim_sample)
        except BaseException:       # a stage or a source that cannot start: nothing left running
            self.close()
            raise

    def _build(self, session, registry, on_sim_sample) -> None:
        profile, robot, config = self.profile, self.robot, self.config
        specs = stage_specs(profile, config)
        for name in config.stages:
            core = make_core(name, profile, config, robot)
            self.cores[name] = core
            self.nodes.append(StageNode(session, specs[name], core, robot, registry))
            if name == "skin":
                topo = LatchedPublisher(session, keys.data_key(robot, "mesh/topology"), keys.stream("mesh/topology").type_name,
                                        registry)
                topo.put(core.topology_message(header(time.time_ns(), "base")))
                self._latched.append(topo)
        footage = self.cores.get("footage")
        self.camera_model = getattr(footage, "camera_model", None)
        """The footage stage's camera model (recorded with the session), None if unknown."""
        if config.camera is not None:
            from softtwin.pipeline.sources import CameraSource
            self.camera_source = CameraSource(session, robot, registry, config.camera)
        if profile.is_constant_curvature:
            self.source = make_flex_source(session, profile, robot, registry, config)
        elif config.source == "sim":
            from softtwin.pipeline.sources import SimSource
            self.source = SimSource(session, profile, robot, registry, seed=config.seed, rate_hz=config.rate_hz,
                                    camera_fps=0.0 if config.camera else config.camera_fps, on_sample=on_sim_sample)
        elif config.source.startswith("serial:"):
            from softtwin.pipeline.sources import SerialSource
            self.source = SerialSource(session, profile, robot, registry, config.source[len("serial:"):],
                                       rate_hz=config.rate_hz)

    def start(self) -> None:
        if self.source is not None:
            self.source.start()
        if self.camera_source is not None:
            self.camera_source.start()

    def stop_source(self) -> None:
        if self.source is not None:
            self.source.close()
            self.source = None
        if self.camera_source is not None:
            self.camera_source.close()

    def close(self) -> None:
        self.stop_source()
        for node in self.nodes:
            node.close()
        for pub in self._latched:
            pub.close()
