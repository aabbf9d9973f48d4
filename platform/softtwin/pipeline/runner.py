"""Wiring: a source and the stages for one robot, in one process or one stage per process.

The same keys either way, so `softtwin run` (all in one) and several `softtwin stage NAME` processes
are interchangeable on the bus. In one process (`fused=True`, `softtwin run` and `softtwin demo`) the
fast stages run as the robot's fused chain (``softtwin.pipeline.fused``: direct calls of the cores on
the source's thread, every output still published), the others as stage nodes; `softtwin stage NAME`
runs its one stage as a node (`fused=False`). Which stages a robot has and how its cores and source
are built is its rig plug-in's (``softtwin.rigs``).
"""

from __future__ import annotations

import time

from softtwin import keys
from softtwin.bus.node import StageNode, StageSpec
from softtwin.bus.publisher import LatchedPublisher
from softtwin.bus.robot_claim import RobotClaim
from softtwin.msgs import header
from softtwin.pipeline.fused import SOURCE_STREAM, FusedChain, fusable
from softtwin.profiles import RobotProfile
from softtwin.rigs import VIZ_SPEC, rig_for
from softtwin.rigs.config import PipelineConfig
from softtwin.sources.live import CameraSource
from softtwin.sources.pacer import Pacer
from softtwin.viz.core import VizConfig, VizCore


def stage_specs(profile: RobotProfile, config: PipelineConfig) -> dict[str, StageSpec]:
    """The stages this kind of robot has, by name: its rig's, and viz (every rig has an armature)."""
    return {**rig_for(profile).stage_specs(config), "viz": VIZ_SPEC}


def default_stages(profile: RobotProfile, config: PipelineConfig) -> tuple[str, ...]:
    """What `softtwin run` runs for this robot."""
    return (*rig_for(profile).default_stages(config), "viz")


def stages_for_model(stages: tuple[str, ...], model_kind: str | None) -> tuple[str, ...]:
    """The stages an ONNX model of `model_kind` runs in: an end-to-end model (`pose`) replaces the ffnn
    stage and makes the shape stage redundant (there are no markers to fit)."""
    if model_kind != "pose" or "ffnn" not in stages:
        return stages
    return tuple(dict.fromkeys("pose" if s == "ffnn" else s for s in stages if s != "shape"))


def make_core(name: str, profile: RobotProfile, config: PipelineConfig, robot: str | None = None):
    """The pure core of a stage, configured from the profile (`robot`, default the profile's id,
    names the viz stage's frames)."""
    if name == "viz":
        return VizCore.from_profile(profile, VizConfig(robot=robot or profile.robot_id, rate_hz=config.viz_rate_hz))
    return rig_for(profile).make_core(name, profile, config)


def drain(pipelines: list["Pipeline"], quiet_s: float = 0.3, limit_s: float = 3.0) -> None:
    """Let the stages finish what is in flight (a frame queued for the footage stage, a pose for the skin
    thread, the last sample of a replay): wait until no stage has received anything for `quiet_s` and no
    chain thread has work pending, at most `limit_s`."""
    end = time.monotonic() + limit_s
    last, since = None, time.monotonic()
    while time.monotonic() < end:
        now_in = tuple((n.counters.in_count, n.counters.out_count) for p in pipelines for n in p.stages)
        if now_in != last or not all(p.idle() for p in pipelines):
            last, since = now_in, time.monotonic()
        elif time.monotonic() - since >= quiet_s:
            return
        time.sleep(0.05)


def stage_summary(stage) -> dict:
    """The run summary of a stage node or a chain stage (the chain's adds its stamp -> published latency)."""
    summary = getattr(stage, "run_summary", None)
    return summary() if summary is not None else stage.counters.run_summary()


class Pipeline:
    """A source (optional) and the stages of one robot on one session: the fused chain and stage nodes
    (`fused=True`), or stage nodes only."""

    def __init__(self, session, profile: RobotProfile, robot: str, registry, config: PipelineConfig,
                 on_sim_sample=None, fused: bool = True) -> None:
        self.profile = profile
        self.robot = robot
        self.config = config
        self.fused = fused
        self.nodes: list[StageNode] = []
        """The stages that run as nodes on their own subscriptions."""
        self.chain: FusedChain | None = None
        """The fused stages (None: none)."""
        self.stages: list = []
        """Every stage (a node or a chain stage, each with `spec` and `counters`), in the config's order."""
        self.cores: dict[str, object] = {}
        self._latched: list[LatchedPublisher] = []
        self.source = None
        self.camera_source = None
        self.camera_model = None
        self._claim = None
        try:
            self._build(session, registry, on_sim_sample)
        except BaseException:       # a stage or a source that cannot start: nothing left running
            self.close()
            raise

    def _build(self, session, registry, on_sim_sample) -> None:
        profile, robot, config = self.profile, self.robot, self.config
        specs = stage_specs(profile, config)
        chained = [name for name in config.stages if self.fused and fusable(specs[name])]
        for name in config.stages:
            core = make_core(name, profile, config, robot)
            self.cores[name] = core
            if name not in chained:
                self.nodes.append(StageNode(session, specs[name], core, robot, registry))
            if name == "skin":
                topo = LatchedPublisher(session, keys.data_key(robot, "mesh/topology"),
                                        keys.stream("mesh/topology").type_name,
                                        registry)
                topo.put(core.topology_message(header(time.time_ns(), "base")))
                self._latched.append(topo)
        footage = self.cores.get("footage")
        self.camera_model = getattr(footage, "camera_model", None)
        """The footage stage's camera model (recorded with the session), None if unknown."""
        if config.camera is not None:
            self.camera_source = CameraSource(session, robot, registry, config.camera)
        if config.source != "none":   # a source publishes the robot's data: one process per robot id
            self._claim = RobotClaim(session, robot, "run")
        self.source = rig_for(profile).make_source(session, profile, robot, registry, config, on_sim_sample)
        if chained:
            fuse = getattr(self.source, "fuse", None)
            self.chain = FusedChain(session, robot, registry, {n: specs[n] for n in chained},
                                    {n: self.cores[n] for n in chained},
                                    fed_streams=(SOURCE_STREAM,) if fuse is not None else ())
            feeder = self.chain.feeder(SOURCE_STREAM)
            if fuse is not None and feeder is not None:
                fuse(feeder)
        hosts = {node.spec.name: node for node in self.nodes}
        if self.chain is not None:
            hosts.update({st.spec.name: st for st in self.chain.stages})
        self.stages = [hosts[name] for name in config.stages]

    def idle(self) -> bool:
        """No chain stage thread has work pending."""
        return self.chain is None or self.chain.idle()

    def start(self, phase: float = 0.0, pacer: Pacer | None = None) -> None:
        """Start the sources; `phase` (0-1): the source's ticks that fraction of a period later, so the
        chains of several robots in one process take turns instead of queueing for the interpreter lock;
        `pacer`: the one thread that ticks the paced sources of every robot of the process."""
        if self.source is not None:
            if phase and hasattr(self.source, "stagger"):
                self.source.stagger(phase)
            if pacer is not None and hasattr(self.source, "stagger"):
                self.source.start(pacer)
            else:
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
        if self.chain is not None:
            self.chain.close()
        for node in self.nodes:
            node.close()
        for pub in self._latched:
            pub.close()
        if self._claim is not None:
            self._claim.close()
