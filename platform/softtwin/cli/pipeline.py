"""`softtwin run`, `softtwin stage NAME` and `softtwin demo`: the reconstruction pipeline on the bus."""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import sys
import threading
import time
from datetime import datetime, timezone
from pathlib import Path

from softtwin import keys
from softtwin.bus.cpu_latency import CpuLatencyError
from softtwin.bus.robot_claim import RobotIdInUseError, first_free_robot
from softtwin.bus.session import BusConfigError, open_session
from softtwin.camera.model import CameraModelError, model_from_recording
from softtwin.cli.bus_args import (
    add_bus_arguments,
    add_cpu_latency_argument,
    bus_config_from_args,
    cpu_latency_request_from_args,
)
from softtwin.cli.common import fail, host_metadata, software_versions, stop_event_on_signals
from softtwin.compare.run import score_recording
from softtwin.errors import ConfigError, SofttwinError
from softtwin.ids import InvalidRobotIdError, validate_robot_id
from softtwin.model.calibrate import card_path_for
from softtwin.msgs import SchemaRegistry
from softtwin.pipeline.runner import Pipeline, PipelineConfig, default_stages, drain, stage_summary, stages_for_model
from softtwin.profiles import ProfileError, load_profile
from softtwin.replay.player import Player, ReplayConfig
from softtwin.replay.timeline import Timeline
from softtwin.rigs import ALL_STAGE_NAMES, rig_for
from softtwin.rigs.config import camera_model_of, given_camera_model
from softtwin.sources.pacer import Pacer


def _common(p: argparse.ArgumentParser, mesh_default: int | None, many_robots: bool = False) -> None:
    p.add_argument("--profile", default="bellows-finger", help="built-in profile name or a TOML file")
    if many_robots:
        p.add_argument("--robot", action="append", default=None,
                       help="robot id (default: the profile's id); repeat it to serve several robots from this "
                       "process, one pipeline each on one Zenoh session (with the sim source robot k runs seed + k)")
    else:
        p.add_argument("--robot", default=None, help="robot id (default: the profile's id)")
    p.add_argument("--model", type=Path, default=None, help="ONNX model (default: the profile's [models] ffnn)")
    p.add_argument("--mesh-vertices", type=int, default=mesh_default,
                   help="procedural mesh density (default: the profile's)" if mesh_default is None
                   else f"procedural mesh density (default {mesh_default})")
    p.add_argument("--mesh-rate", type=float, default=30.0, metavar="HZ", help="maximum mesh rate (default 30)")
    p.add_argument("--viz-rate", type=float, default=30.0, metavar="HZ",
                   help="maximum rate of the viz stage's MarkerArray and TF for Foxglove and RViz (default 30)")
    p.add_argument("--seed", type=int, default=0, help="seed of the virtual actuator")
    p.add_argument("--unit", type=int, default=None,
                   help="seed of the simulated print (default: the profile's unit, 2018): run a network calibrated "
                        "on one unit against another (recorded in truth/state, scored apart by compare)")
    p.add_argument("--curvature-from", default=None, choices=("radius", "camera/radius"),
                   help="single-chamber robots: the stream the arc stage reads (default: radius with a "
                   "state model, else camera/radius)")
    p.add_argument("--camera-model", default=None, metavar="FILE.json|sim",
                   help="camera model (`softtwin camera model`): footage markers in mm (default: the virtual "
                   "camera's with the sim source), and the one a pixel model (import-matlab) needs to publish mm")
    add_bus_arguments(p)


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--source", default="sim", help="sim (default), serial:PORT or replay:FILE")
    p.add_argument("--rate", type=float, default=None, metavar="HZ", help="sensor rate (default: the profile's)")
    p.add_argument("--camera-fps", type=float, default=30.0, help="virtual camera rate, 0 for none (sim source)")
    p.add_argument("--camera", default=None, metavar="device:N|video:FILE",
                   help="frames of a real camera or a video file (at its pace) instead of the virtual camera")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    p.add_argument("--stages", default=None, metavar="A,B,...",
                   help="the stages to run, comma-separated (default: all of the profile's; e.g. ffnn,shape,skin "
                   "leaves the footage stage out where no camera runs)")
    add_cpu_latency_argument(p)
    _common(p, None, many_robots=True)


def add_stage_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("name", choices=ALL_STAGE_NAMES + ("source",),
                   help="the stage to run alone (flex-finger: curvature, state, arc, skin)")
    p.add_argument("--source", default="sim", help="for `stage source`: sim or serial:PORT")
    p.add_argument("--rate", type=float, default=None, metavar="HZ")
    p.add_argument("--camera-fps", type=float, default=0.0)
    p.add_argument("--duration", type=float, default=None, metavar="S")
    add_cpu_latency_argument(p)
    _common(p, None, many_robots=True)


def add_demo_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--duration", type=float, default=20.0, metavar="S", help="seconds to run (default 20)")
    p.add_argument("-o", "--output", type=Path, default=None, help="recording (default recordings/demo-<UTC>.mcap)")
    p.add_argument("--no-camera", action="store_true", help="no virtual camera frames")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--calibration-configurations", type=int, default=100, metavar="N",
                   help="configurations of the loop's calibration session (default 100)")
    p.add_argument("--evaluation-configurations", type=int, default=30, metavar="N",
                   help="configurations of the loop's evaluation session, with unseen obstacles (default 30)")
    _common(p, 10_000)
    p.description = (f"{p.description}. Without --model it first runs the calibration loop a lab would: "
                     "a calibration session with the camera, labels from its footage, training, an evaluation "
                     "session with obstacles the calibration never saw, compared against its footage and the "
                     "virtual truth (beside a network trained on virtual truth and a ridge baseline); the "
                     "files go to OUTPUT-loop/. With --model only the live part runs.")


def _model_of(args, profile) -> Path | None:
    """--model, else the model the robot's rig runs by default."""
    return args.model if args.model is not None else rig_for(profile).default_model(profile)


def _robots(args, profile) -> list[str]:
    """The --robot ids (validated, no repeats); several only where each robot can have its own source."""
    given = args.robot if isinstance(args.robot, list) else ([args.robot] if args.robot else [])
    robots = [validate_robot_id(r) for r in given] or [validate_robot_id(profile.robot_id)]
    if len(set(robots)) != len(robots):
        raise ConfigError(f"--robot given twice: {', '.join(sorted({r for r in robots if robots.count(r) > 1}))}")
    if len(robots) > 1 and (str(getattr(args, "source", "sim")).startswith(("serial:", "replay:"))
                            or getattr(args, "camera", None)):
        raise ConfigError("several --robot need the sim source (a serial port, a replay or a camera belongs to "
                         "one robot: run one process per robot)")
    return robots


def _setup(args, stages: tuple[str, ...] | None, source: str, camera_fps: float):
    """`stages` None: the profile's default stages."""
    profile = load_profile(args.profile)
    robot = _robots(args, profile)[0]
    model = _model_of(args, profile)
    config = PipelineConfig(source=source, model_path=model, curvature_input=getattr(args, "curvature_from", None),
                            mesh_vertices=args.mesh_vertices or profile.mesh.vertices, mesh_rate_hz=args.mesh_rate,
                            camera_fps=camera_fps, seed=args.seed, unit=getattr(args, "unit", None),
                            rate_hz=getattr(args, "rate", None),
                            stages=() if stages is None else stages,
                            camera_model=args.camera_model, camera=getattr(args, "camera", None),
                            viz_rate_hz=getattr(args, "viz_rate", PipelineConfig.viz_rate_hz))
    if stages is None:
        config = dataclasses.replace(config, stages=default_stages(profile, config))
    if model is not None and "ffnn" in config.stages:
        # lazy: pulls in onnxruntime
        from softtwin.model.outputs import model_outputs_of_file

        outputs = model_outputs_of_file(model) if model.is_file() else None
        config = dataclasses.replace(config, stages=stages_for_model(config.stages, outputs and outputs.kind))
    if "ffnn" in config.stages and config.camera_model is not None:
        given_camera_model(config)   # a bad --camera-model file fails here, with its reason
    if "footage" in config.stages or "curvature" in config.stages:
        camera_model_of(config)   # a bad --camera-model file fails here, with its reason
        if config.camera_model is None and str(getattr(args, "source", "")).startswith("replay:"):
            config = _recorded_camera_model(config, Path(args.source[len("replay:"):]))
    return profile, robot, config


def _model_ready(args, profile, config: PipelineConfig, can_train: bool) -> None:
    """No dead end for a newcomer: a missing default model is trained on the virtual actuator as `softtwin demo`
    does (when the virtual actuator is the source), else the error names the commands that make one."""
    if not {"ffnn", "pose"} & set(config.stages) or config.model_path is None \
            or config.model_path.exists():
        return
    # lazy: loads only when the command runs (keeps the CLI's start light)
    from softtwin.pipeline.model_setup import ensure_model, how_to_make

    if not can_train or args.model is not None:
        raise ConfigError(f"model file {config.model_path} not found; {how_to_make(profile, config.model_path)}")
    print(f"no model at {config.model_path}: training one on the virtual actuator as `softtwin demo` does "
          "(once, about half a minute) ...", file=sys.stderr)
    ensure_model(profile, config.model_path, seed=config.seed, say=lambda m: print(f"  {m}", file=sys.stderr))


def _recorded_camera_model(config: PipelineConfig, recording: Path) -> PipelineConfig:
    """With a replay source, the footage stage maps pixels to mm with the recording's camera model."""
    model = model_from_recording(recording)
    return config if model is None else dataclasses.replace(config, camera_model=model)


def _serve(pipelines: list[Pipeline], duration: float | None, replay_player=None) -> Pacer:
    """Run until the duration, a signal or the replay's end; the pacer is stopped by the caller once the
    sources are (their counts final)."""
    stop = stop_event_on_signals()
    deadline = None if duration is None else time.monotonic() + duration
    pacer = Pacer("sources")        # every robot's paced source on one thread, ticks spread over the period
    for k, pipeline in enumerate(pipelines):
        pipeline.start(phase=k / len(pipelines), pacer=pacer)
    pacer.start()
    if replay_player is not None:
        threading.Thread(target=replay_player.run, daemon=True).start()
    while not stop.wait(0.1):
        if deadline is not None and time.monotonic() >= deadline:
            break
        if replay_player is not None and replay_player.finished.is_set():
            break
    if replay_player is not None:
        replay_player.stop()
    return pacer


def _replay_source(session, source: str, robot: str):
    timeline = Timeline([Path(source[len("replay:"):])],
                        include=(keys.data_key(robot, "sensors/raw"), keys.data_key(robot, "camera/image")))
    return Player(session, timeline, ReplayConfig())


def run(args: argparse.Namespace) -> int:
    replay = args.source.startswith("replay:")
    stages = (None if args.stages is None
              else tuple(dict.fromkeys(x.strip() for x in args.stages.split(",") if x.strip())))
    if stages == ():
        return fail("--stages names no stage")
    return _run_pipeline(args, stages, "none" if replay else args.source, replay, "the pipeline",
                         lambda profile, robot, config: f"running {profile.name} as {robot}: source {args.source}, "
                         f"stages {', '.join(config.stages)}; keys softtwin/{robot}/...; Ctrl-C to stop")


def run_stage(args: argparse.Namespace) -> int:
    alone = args.name == "source"
    return _run_pipeline(args, () if alone else (args.name,), args.source if alone else "none", False,
                         f"stage {args.name}",
                         lambda profile, robot, config: f"stage {args.name} for {robot} on softtwin/{robot}/..."
                         + ("" if config.stages == (args.name,) else
                            f" (the model is end-to-end: runs as {', '.join(config.stages)})") + "; Ctrl-C to stop")


def _run_pipeline(args, stages: tuple[str, ...] | None, source: str, replay: bool, what: str, banner) -> int:
    """Shared by `run` and `stage`: set up, serve until the duration or a signal, print the summary."""
    try:
        profile, robot, config = _setup(args, stages, source, args.camera_fps)
        cpu_latency = cpu_latency_request_from_args(args)   # a bad flag is refused before any model is made
    except (ProfileError, InvalidRobotIdError, CpuLatencyError, ConfigError, CameraModelError, OSError) as exc:
        return fail(str(exc))
    try:
        _model_ready(args, profile, config, can_train=what == "the pipeline" and source == "sim")
    except (SofttwinError, OSError) as exc:   # ConfigError (no model), or training's own (CalibrationError, ...)
        if cpu_latency is not None:
            cpu_latency.close()
        return fail(str(exc))
    if cpu_latency is not None:
        print(f"holding /dev/cpu_dma_latency at {cpu_latency.limit_us} us while running", file=sys.stderr)
    try:
        return _serve_pipeline(args, profile, robot, config, replay, what, banner)
    finally:
        if cpu_latency is not None:
            cpu_latency.close()


def _serve_pipeline(args, profile, robot, config, replay: bool, what: str, banner) -> int:
    try:
        session = open_session(bus_config_from_args(args))
    except (BusConfigError, OSError) as exc:
        return fail(str(exc))
    robots = _robots(args, profile)
    registry = SchemaRegistry.default()
    pipelines: list[Pipeline] = []
    try:
        for k, name in enumerate(robots):
            pipelines.append(Pipeline(session, profile, name, registry,
                                      dataclasses.replace(config, seed=config.seed + k),
                                      fused=what == "the pipeline"))   # `stage NAME`: one node
        player = _replay_source(session, args.source, robot) if replay else None
    except (SofttwinError, OSError) as exc:   # a bad stage, model, port or camera; a bug keeps its traceback
        for pipeline in pipelines:
            pipeline.close()
        session.close()
        return fail(f"cannot start {what}: {exc}")
    for name in robots:
        print(banner(profile, name, config), file=sys.stderr)
    pacer = _serve(pipelines, args.duration, player)
    sources = [(p.source, p.camera_source) for p in pipelines]
    for pipeline in pipelines:
        pipeline.stop_source()  # no tick after this: its counts are final
    pacer.stop()
    drain(pipelines)
    summaries = {p.robot: _summary(p, source, camera) for p, (source, camera) in zip(pipelines, sources)}
    for pipeline in pipelines:
        pipeline.close()
    session.close()
    print(json.dumps(summaries[robot] if len(robots) == 1 else summaries))
    return 0


def _summary(pipeline: Pipeline, source, camera) -> dict:
    """Per stage: its counters (a chain stage's with its stamp -> published latency) and a core's own
    outcome counts (the arc stage: ok, straight, no_fit, degenerate, rejected); then the source's and the
    camera's."""
    summary = {n.spec.name: {**stage_summary(n),
                             **getattr(pipeline.cores[n.spec.name], "outcome_counts", {})} for n in pipeline.stages}
    if source is not None:
        summary["source"] = getattr(source, "summary", source.counters.run_summary)()
    if camera is not None:
        summary["camera"] = camera.summary()
    return summary


def _adopt_model(model: Path, profile_model: Path | None, say) -> None:
    """The loop's footage-trained model becomes the profile's model when it has none yet, so
    `softtwin run` finds it; an existing model is never replaced."""
    if profile_model is None or profile_model.exists():
        return
    profile_model.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(model, profile_model)
    shutil.copyfile(card_path_for(model), card_path_for(profile_model))
    say(f"demo: {profile_model} had no model: the footage-trained one is copied there (softtwin run uses it)")


def _free_robot(bus, preferred: str, say) -> str:
    """The demo's robot id: the profile's, or the next free one when another process on this bus uses it."""
    session = open_session(bus)
    try:
        robot = first_free_robot(session, preferred)
    finally:
        session.close()
    if robot != preferred:
        say(f"demo: robot id {preferred} is in use on this bus (another softtwin process); this demo runs as {robot}")
    return robot


def run_demo(args: argparse.Namespace) -> int:
    # lazy: loads only when the command runs (keeps the CLI's start light)
    from softtwin.pipeline.demo import DemoConfig, format_summary, run_demo_session

    try:
        profile, robot, config = _setup(args, None, "sim", 0.0 if args.no_camera else 30.0)
        output = args.output or Path("recordings") / f"demo-{datetime.now(timezone.utc):%Y%m%d-%H%M%S}.mcap"
        demo = DemoConfig(duration_s=args.duration, output=output)
        bus = bus_config_from_args(args)
    except SofttwinError as exc:
        return fail(str(exc))
    if not rig_for(profile).has_demo:
        return fail(f"softtwin demo runs the bellows finger's virtual actuator and network; for {profile.name} use "
                    f"`softtwin session --profile {profile.name}` or `softtwin run --profile {profile.name}`")
    meta = {**software_versions(), **host_metadata(), "command": " ".join(sys.argv)}
    def say(message: str) -> None:
        print(message, file=sys.stderr)

    if args.robot is None:
        try:
            robot = _free_robot(bus, robot, say)
        except (BusConfigError, RobotIdInUseError, OSError) as exc:
            return fail(str(exc))

    stop = stop_event_on_signals()
    loop = None
    if args.model is None:
        # lazy: loads only when the command runs (keeps the CLI's start light)
        from softtwin.pipeline.demo_loop import LoopConfig, run_loop

        try:
            loop_config = LoopConfig(folder=output.parent / f"{output.stem}-loop",
                                     calibration_configurations=args.calibration_configurations,
                                     evaluation_configurations=args.evaluation_configurations, seed=args.seed)
            loop = run_loop(profile, robot, loop_config, bus, meta, score=score_recording, say=say, stop=stop)
        except (SofttwinError, OSError) as exc:
            return fail(str(exc))
        _adopt_model(Path(loop["model"]), config.model_path, say)
        config = dataclasses.replace(config, model_path=Path(loop["model"]), camera_model=Path(loop["camera"]["model"]))
        say(f"demo: live part with the footage-trained model {loop['model']}; its footage converted to mm with the "
            f"lab's camera model {loop['camera']['model']}")
    try:
        summary = run_demo_session(profile, robot, config, demo, bus, meta, say=say, stop=stop)
    except (SofttwinError, OSError) as exc:
        return fail(str(exc))
    if loop is not None:
        summary["loop"] = loop
    print(json.dumps(summary, indent=2) if args.json else format_summary(summary))
    return 0
