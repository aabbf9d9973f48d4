"""Offline reprocessing: rerun the stage cores over a recording as fast as possible, no Zenoh.

`reprocess(sources, model, output, ...)` reads the recording with `Timeline` (bit-faithful
samples, several files or a split-session manifest merged by log time), decodes the input
stream of the first chosen stage (`sensors/raw` for ffnn, `markers` for shape, `armature` for
skin and viz) with the schema registry, calls the cores' `step` directly in chain order
(ffnn -> shape -> skin -> viz; pose -> skin -> viz for an end-to-end model, chosen from its metadata) and
writes a new MCAP file with `SessionWriter`:

- every original sample is copied unchanged (payload, encoding, attachment, log and publish
  time, sequence), so the original streams of the output are byte-identical to the input's;
- the new outputs go on `softtwin/<robot>/reprocessed/<stream>` (`keys.reprocessed_key`),
  so they sit beside the originals without colliding;
- time: a new message gets the log time and publish time of the source sample it derives
  from, and its header stamp is the sensor stamp, propagated by the cores as live;
- viz (`viz/markers`, `viz/tf`, the ROS 2 visualisation types) reads several streams: those the
  chosen stages before it recompute, the recorded ones for the rest (`--stages viz` alone adds
  the standard visualisation streams to an older recording); it steps on the armature after the
  rest of the chain has handled the same sample, so its mesh is that sample's, as far as there is one;
- metadata (`softtwin.session`): the model path and sha256, the source files (size, sha256,
  session id), the stages, the profile and robot, software versions and the original
  session's metadata; attachments: the original ones, plus the new model, its card, the rig
  and the profile under `reprocessed/`.

Errors a person can fix (missing model, a file that is not a recording, an output that
exists, a robot that is not in the recording) raise `ReprocessError` with a one-line message.
"""

from __future__ import annotations

import hashlib
import json
import logging
import platform
import time
import uuid
from collections import Counter
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Iterable

from softtwin import keys
from softtwin.bus.attachment import seq_attachment
from softtwin.errors import SofttwinError
from softtwin.ids import InvalidRobotIdError, validate_robot_id
from softtwin.mcapio.records import RecordingError
from softtwin.msgs import SchemaRegistry
from softtwin.profiles import ProfileError, RobotProfile, load_profile
from softtwin.record import layout
from softtwin.record.files import OutputError, SessionPaths
from softtwin.record.writer import Received, SessionWriter, TypeChangedError, WriterConfig
from softtwin.replay.timeline import Timeline

log = logging.getLogger(__name__)

ORDER = ("ffnn", "shape", "skin", "viz")
E2E_ORDER = ("pose", "skin", "viz")
DEFAULT_STAGES = ORDER[:3]
DEFAULT_PROFILE = "bellows-finger"
TIME_POLICY = ("log_time and publish_time of a reprocessed message are those of the source message it derives "
               "from; header stamps are the sensor sample's, propagated by the stage cores")


class ReprocessError(SofttwinError, ValueError):
    """A reprocessing run that cannot start or finish, with a message meant for a person."""


@dataclass
class StageTally:
    """What one core did over the recording."""

    name: str
    input: int = 0
    output: int = 0
    no_output: int = 0
    errors: int = 0
    step_s: float = 0.0
    details: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"stage": self.name, "in": self.input, "out": self.output, "no_output": self.no_output,
                "errors": self.errors, "step_us_mean": self.step_s / max(self.input, 1) * 1e6, **self.details}


@dataclass
class ReprocessReport:
    """The outcome of `reprocess`."""

    output: Path
    files: list[Path]
    sources: list[Path]
    profile: str
    robot: str
    stages: tuple[str, ...]
    input_key: str
    model: str | None
    model_sha256: str | None
    messages_read: int = 0
    copied: int = 0
    input_frames: int = 0
    decode_errors: int = 0
    refused_type_change: int = 0
    written_new: dict[str, int] = field(default_factory=dict)
    tallies: dict[str, StageTally] = field(default_factory=dict)
    seconds: float = 0.0

    @property
    def frames_per_s(self) -> float:
        return self.input_frames / self.seconds if self.seconds > 0 else 0.0

    def as_dict(self) -> dict:
        return {"output": str(self.output), "files": [str(f) for f in self.files],
                "sources": [str(s) for s in self.sources], "profile": self.profile, "robot": self.robot,
                "stages": list(self.stages), "input_key": self.input_key, "model": self.model,
                "model_sha256": self.model_sha256, "messages_read": self.messages_read, "copied": self.copied,
                "input_frames": self.input_frames, "decode_errors": self.decode_errors,
                "refused_type_change": self.refused_type_change,
                "written_new": dict(self.written_new),
                "stage_counters": {n: t.as_dict() for n, t in self.tallies.items()},
                "seconds": self.seconds, "frames_per_s": self.frames_per_s}


def parse_stages(stages: str | Iterable[str]) -> tuple[str, ...]:
    """`"ffnn,shape,skin"` (or a sequence) -> a contiguous run of the chain ffnn -> shape -> skin -> viz, or of
    the end-to-end chain pose -> skin -> viz."""
    names = tuple(s.strip() for s in (stages.split(",") if isinstance(stages, str) else stages) if s.strip())
    if not names:
        raise ReprocessError("no stages given; choose a run of ffnn,shape,skin,viz")
    unknown = [n for n in names if n not in ORDER + E2E_ORDER]
    if unknown:
        raise ReprocessError(f"unknown stage(s) {', '.join(unknown)}; stages: {', '.join(ORDER + E2E_ORDER[:1])}")
    chain = E2E_ORDER if "pose" in names else ORDER
    start = chain.index(names[0]) if names[0] in chain else -1
    if start < 0 or names != chain[start:start + len(names)]:
        raise ReprocessError(f"stages {','.join(names)} are not a run of the chain ffnn -> shape -> skin -> viz "
                             f"(e.g. ffnn,shape,skin, shape,skin or viz) or pose -> skin -> viz (an end-to-end model)")
    return names


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def software_versions() -> dict[str, str]:

    out = {"python": platform.python_version()}
    for dist in ("softtwin", "eclipse-zenoh", "mcap", "mcap-ros2-support", "numpy", "scipy", "onnxruntime"):
        try:
            out[dist] = version(dist)
        except PackageNotFoundError:
            out[dist] = "not installed"
    return out


def _open_timeline(sources: list[Path]):

    for src in sources:
        if not src.exists():
            raise ReprocessError(f"{src}: no such file")
    try:
        return Timeline(sources)
    except RecordingError as exc:
        raise ReprocessError(str(exc)) from None
    except Exception as exc:  # a file that is not MCAP at all, an unreadable manifest, ...
        raise ReprocessError(f"cannot read the recording {', '.join(map(str, sources))}: "
                             f"{type(exc).__name__}: {exc}") from None


def _source_metadata(timeline) -> tuple[list[dict], dict[str, str]]:
    """Per file: path, size, sha256, session id; and the first file's session metadata."""
    files, first_session = [], {}
    for f in timeline.files:
        session = {}
        try:
            for record in f.reader.iter_metadata():
                if record.name == layout.SESSION_METADATA:
                    session = dict(record.metadata)
                    break
        except Exception:
            log.warning("%s: metadata unreadable", f.path)
        if not first_session:
            first_session = session
        files.append({"path": str(Path(f.path).resolve()), "bytes": Path(f.path).stat().st_size,
                      "sha256": file_sha256(Path(f.path)), "session_id": session.get("session_id", "")})
    return files, first_session


def _source_attachments(timeline) -> list[tuple[str, str, bytes]]:
    out, seen = [], set()
    for f in timeline.files:
        try:
            for att in f.reader.iter_attachments():
                ident = (att.name, hashlib.sha256(att.data).hexdigest())
                if ident not in seen:
                    seen.add(ident)
                    out.append((att.name, att.media_type, bytes(att.data)))
        except Exception:
            log.warning("%s: attachments unreadable, not copied", f.path)
    return out


def _resolve_profile(profile, source_session: dict[str, str]) -> RobotProfile:
    if isinstance(profile, RobotProfile):
        return profile
    name = profile if profile is not None else source_session.get("profile") or DEFAULT_PROFILE
    try:
        return load_profile(name)
    except ProfileError as exc:
        hint = "" if profile is not None else " (named by the recording's metadata; pass --profile)"
        raise ReprocessError(f"{exc}{hint}") from None


def _resolve_robot(robot: str | None, timeline, input_stream: str) -> str:

    topics = timeline.topics()
    have = sorted({parsed[0] for t in topics if (parsed := keys.parse_data_key(t)) and parsed[1] == input_stream})
    if robot is not None:
        try:
            validate_robot_id(robot)
        except InvalidRobotIdError as exc:
            raise ReprocessError(str(exc)) from None
        if robot not in have:
            raise ReprocessError(f"the recording has no {keys.data_key(robot, input_stream)}"
                                 + (f"; robots with {input_stream}: {', '.join(have)}" if have else
                                    f"; no robot has {input_stream} in it"))
        return robot
    if not have:
        raise ReprocessError(f"the recording has no softtwin/<robot>/{input_stream} stream to reprocess")
    if len(have) > 1:
        raise ReprocessError(f"several robots have {input_stream} ({', '.join(have)}); choose one with --robot")
    return have[0]


def _make_cores(stages, profile: RobotProfile, model: Path | None, mesh_vertices: int, mesh_rate_hz: float,
                robot: str, camera_model=None):
    # lazy: pulls in onnxruntime
    from softtwin.model.runtime import ModelLoadError

    # lazy: pulls in scipy
    from softtwin.pipeline.runner import PipelineConfig, make_core

    config = PipelineConfig(source="none", model_path=model, mesh_vertices=mesh_vertices,
                            mesh_rate_hz=mesh_rate_hz, camera_fps=0.0, stages=stages, camera_model=camera_model)
    cores = {}
    for name in stages:
        try:
            cores[name] = make_core(name, profile, config, robot)
        except (ModelLoadError, ValueError) as exc:
            what = f"model {model}" if name in ("ffnn", "pose") else f"stage {name}"
            raise ReprocessError(f"cannot load {what}: {exc}") from None
        except Exception as exc:  # onnxruntime raises its own exception types for a garbage file
            what = f"model {model}" if name in ("ffnn", "pose") else f"stage {name}"
            raise ReprocessError(f"cannot load {what}: {type(exc).__name__}: {str(exc).splitlines()[0][:200]}") \
                from None
    return cores


def _camera_model(given):
    """A CameraModel from a file path (or as given); a bad file is a ReprocessError with its reason."""
    if given is None or not isinstance(given, (str, Path)):
        return given
    # lazy: pulls in cv2
    from softtwin.camera.model import CameraModel, CameraModelError

    try:
        return CameraModel.load(given)
    except CameraModelError as exc:
        raise ReprocessError(f"camera model: {exc}") from None


def _mesh_vertices_of(source_session: dict[str, str], profile: RobotProfile) -> int:
    try:
        n = json.loads(source_session.get("pipeline", "{}")).get("mesh_vertices")
        if isinstance(n, int) and n >= 100:
            return n
    except (ValueError, AttributeError):
        pass
    return profile.mesh.vertices


def reprocess(sources: Path | str | Iterable[Path | str], model: Path | str | None, output: Path | str,
              profile: RobotProfile | str | Path | None = None, robot: str | None = None,
              stages: str | Iterable[str] = DEFAULT_STAGES, progress: bool = False, *,
              mesh_vertices: int | None = None, mesh_rate_hz: float = 30.0,
              metadata: dict[str, str] | None = None, compression: str = "zstd",
              camera_model=None) -> ReprocessReport:
    """Rerun `stages` over the recording `sources` into `output`; see the module docstring.

    `model` is the ONNX model of the ffnn stage (required iff ffnn is among the stages);
    `profile` defaults to the one the recording names (else bellows-finger), `robot` to the one
    robot that has the first stage's input stream, `mesh_vertices` to the recording's mesh
    density (else the profile's). `metadata` is added to the session metadata (e.g. the command
    line). `progress` shows a tqdm bar over the messages on stderr. `camera_model` (a CameraModel or a
    camera model JSON file) maps a pixel model's markers to mm.
    """
    # lazy: pulls in scipy
    from softtwin.pipeline.runner import stage_specs

    # lazy: pulls in scipy
    from softtwin.rigs.config import PipelineConfig

    t_start = time.perf_counter()
    if isinstance(sources, (str, Path)):
        sources = [sources]
    sources = [Path(s) for s in sources]
    if not sources:
        raise ReprocessError("no recording given")
    output = Path(output)
    stages = parse_stages(stages)
    model_path: Path | None = None
    if {"ffnn", "pose"} & set(stages):
        if model is None:
            raise ReprocessError("the ffnn stage needs a model: pass --model M.onnx (or start at --stages shape,skin)")
        model_path = Path(model)
        if not model_path.is_file():
            raise ReprocessError(f"model {model_path} not found")
        # lazy: pulls in onnxruntime
        from softtwin.model.outputs import model_outputs_of_file

        # lazy: pulls in scipy
        from softtwin.pipeline.runner import stages_for_model

        outputs = model_outputs_of_file(model_path)
        stages = stages_for_model(stages, outputs and outputs.kind)
    elif model is not None:
        raise ReprocessError("--model is used by the ffnn stage only; add ffnn to --stages or drop --model")
    if output.suffix != ".mcap":
        raise ReprocessError(f"output must end in .mcap, got {output}")
    out_resolved = output.resolve()
    for src in sources:
        if src.exists() and src.resolve() == out_resolved:
            raise ReprocessError(f"the output {output} is one of the inputs; choose another -o name")
    try:
        SessionPaths(output, split=False).check_free()  # early: before reading anything (the writer checks again)
    except OutputError as exc:
        raise ReprocessError(str(exc)) from None

    timeline = _open_timeline(sources)
    writer = None
    try:
        topics = timeline.topics()
        prefix_hits = [t for t in topics if (p := keys.parse_data_key(t)) and
                       p[1].startswith(keys.REPROCESSED + "/")]
        if prefix_hits:
            raise ReprocessError(f"the recording already holds reprocessed streams ({prefix_hits[0]}, ...); "
                                 f"reprocess the original recording instead")
        source_files, source_session = _source_metadata(timeline)
        prof = _resolve_profile(profile, source_session)
        specs = stage_specs(prof, PipelineConfig(source="none", stages=()))
        input_stream = specs[stages[0]].input_stream
        robot = _resolve_robot(robot, timeline, input_stream)
        n_vertices = mesh_vertices or _mesh_vertices_of(source_session, prof)
        camera = _camera_model(camera_model)
        cores = _make_cores(stages, prof, model_path, n_vertices, mesh_rate_hz, robot, camera)
        ffnn_core = cores.get("ffnn")
        pixel_camera = camera if ffnn_core is not None and ffnn_core.outputs.in_pixels else None
        model_sha = file_sha256(model_path) if model_path is not None else None

        registry = SchemaRegistry.default()
        input_key = keys.data_key(robot, input_stream)
        keys.stream(input_stream)                   # validates the input stream (raises InvalidKey)
        out_streams = [s for name in stages for s in specs[name].output_streams]
        out_keys = {s: keys.reprocessed_key(robot, s) for s in out_streams}
        out_types = {s: keys.stream(s).type_name for s in out_streams}
        if "skin" in stages:
            out_keys["mesh/topology"] = keys.reprocessed_key(robot, "mesh/topology")
            out_types["mesh/topology"] = keys.stream("mesh/topology").type_name
        out_enc = {s: registry.zenoh_encoding(t) for s, t in out_types.items()}

        session_meta = {
            **software_versions(), "command": "reprocess", "profile": prof.name, "robot": robot,
            "pipeline": json.dumps({"source": "reprocess", "model": str(model_path.resolve()) if model_path else None,
                                    "mesh_vertices": n_vertices, "stages": list(stages)}),
            "reprocess.stages": ",".join(stages), "reprocess.input_key": input_key,
            "reprocess.key_prefix": f"{keys.ROOT}/{robot}/{keys.REPROCESSED}/",
            "reprocess.model": str(model_path.resolve()) if model_path else "",
            "reprocess.model_sha256": model_sha or "",
            "reprocess.model_outputs": cores["ffnn"].outputs.describe() if "ffnn" in cores else
            ("pose parameters" if "pose" in cores else ""),
            "reprocess.sources": json.dumps(source_files),
            "reprocess.mesh_vertices": str(n_vertices), "reprocess.mesh_rate_hz": str(mesh_rate_hz),
            "reprocess.time_policy": TIME_POLICY,
            "source.session": json.dumps(source_session),
            **(metadata or {}),
        }
        attachments = _source_attachments(timeline)
        if model_path is not None:
            # lazy: pulls in scipy
            from softtwin.model.calibrate import card_path_for
            attachments.append((f"reprocessed/{model_path.name}", "application/onnx", model_path.read_bytes()))
            card = card_path_for(model_path)
            if card.is_file():
                attachments.append((f"reprocessed/{card.name}", "application/json", card.read_bytes()))
        if pixel_camera is not None:   # the calibration the model's pixels were mapped to mm with
            attachments.append(("reprocessed/ffnn_camera_model.json", "application/json",
                                pixel_camera.to_json().encode()))
        if "skin" in stages:
            # lazy: pulls in scipy
            from softtwin.skin.gltf import rig_to_glb_bytes
            attachments.append((f"reprocessed/{prof.name}-rig.glb", "model/gltf-binary",
                                rig_to_glb_bytes(cores["skin"].rig)))
        if prof.source_path is not None and Path(prof.source_path).is_file():
            attachments.append((f"reprocessed/{prof.name}.toml", "application/toml",
                                Path(prof.source_path).read_bytes()))
        try:
            writer = SessionWriter(WriterConfig(output=output, compression=compression, fsync=False,
                                                flush_interval_s=60.0),
                                   registry, uuid.uuid4().hex, {k: str(v) for k, v in session_meta.items()},
                                   attachments)
        except (OutputError, OSError) as exc:
            raise ReprocessError(str(exc)) from None

        report = ReprocessReport(output=output, files=[], sources=sources, profile=prof.name, robot=robot,
                                 stages=stages, input_key=input_key, model=str(model_path) if model_path else None,
                                 model_sha256=model_sha)
        tallies = {name: StageTally(name) for name in stages}
        report.tallies = tallies
        written_new: Counter[str] = Counter()
        seqs: Counter[str] = Counter()
        linear = tuple(name for name in stages if name != "viz")
        chain = [(name, cores[name], specs[name]) for name in linear]
        next_input = {name: (specs[linear[i + 1]].input_stream if i + 1 < len(linear) else None)
                      for i, name in enumerate(linear)}
        topology_written = False
        viz = cores.get("viz")
        viz_spec = specs["viz"]
        recomputed = set(out_types) - set(viz_spec.output_streams)
        # the recorded streams viz reads where no chosen stage recomputes them
        viz_recorded = {keys.data_key(robot, s): s for s in (viz_spec.input_stream, *viz_spec.side_inputs)
                        if s not in recomputed} if viz is not None else {}
        viz_pending: list[tuple[dict, int, int]] = []

        def emit(stream: str, message: dict, log_time_ns: int, publish_time_ns: int) -> None:
            payload = registry.encode(out_types[stream], message)
            key = out_keys[stream]
            writer.write(Received(log_time_ns, key, payload, out_enc[stream], seq_attachment(seqs[key]),
                                  publish_time_ns))
            seqs[key] += 1
            written_new[stream] += 1
            if viz is not None:
                viz_input(stream, message, log_time_ns, publish_time_ns)

        def viz_input(stream: str, message: dict, log_time_ns: int, publish_time_ns: int) -> None:
            if stream == viz_spec.input_stream:
                viz_pending.append((message, log_time_ns, publish_time_ns))
            elif stream in viz_spec.side_inputs:
                viz.feed(stream, message)

        def run_viz() -> None:
            """The armatures of this sample, after the chain: the skin stage has fed its mesh."""
            tally = tallies["viz"]
            for message, log_time_ns, publish_time_ns in viz_pending:
                tally.input += 1
                t0 = time.perf_counter()
                try:
                    out = viz.step(message)
                except Exception:
                    tally.errors += 1
                    log.exception("viz: step failed")
                    continue
                finally:
                    tally.step_s += time.perf_counter() - t0
                if out is None:
                    tally.no_output += 1
                    continue
                try:
                    for stream, msg in out.items():
                        emit(stream, msg, log_time_ns, publish_time_ns)
                except (ValueError, KeyError, TypeError):
                    tally.errors += 1
                    log.exception("viz: output does not encode")
                    continue
                tally.output += 1
            viz_pending.clear()

        def run_chain(message: dict, log_time_ns: int, publish_time_ns: int) -> None:
            nonlocal topology_written
            current = message
            for name, core, spec in chain:
                tally = tallies[name]
                tally.input += 1
                t0 = time.perf_counter()
                try:
                    out = core.step(current)
                except Exception:
                    tally.errors += 1
                    log.exception("%s: step failed", name)
                    return
                finally:
                    tally.step_s += time.perf_counter() - t0
                if out is None:
                    tally.no_output += 1
                    return
                outputs = {spec.output_streams[0]: out} if len(spec.output_streams) == 1 else out
                if name == "skin" and not topology_written:
                    emit("mesh/topology", core.topology_message(out["header"]), log_time_ns, publish_time_ns)
                    topology_written = True
                try:
                    for stream, msg in outputs.items():
                        emit(stream, msg, log_time_ns, publish_time_ns)
                except (ValueError, KeyError, TypeError):
                    tally.errors += 1
                    log.exception("%s: output does not encode", name)
                    return
                tally.output += 1
                following = next_input[name]
                if following is None:
                    return
                current = outputs[following]

        # lazy: loaded only when this runs
        from tqdm import tqdm

        bar = tqdm(total=timeline.message_count, unit="msg", unit_scale=True, disable=not progress,
                   desc="reprocess", mininterval=0.5, dynamic_ncols=True)
        pending = 0
        try:
            for sample in timeline.samples():
                report.messages_read += 1
                try:
                    writer.write(Received(sample.log_time_ns, sample.key, sample.payload, sample.encoding,
                                          sample.attachment, sample.publish_time_ns))
                    report.copied += 1
                except TypeChangedError as exc:  # files of different sessions with another type on one key
                    report.refused_type_change += 1
                    log.warning("%s", exc)
                if sample.key == input_key:
                    report.input_frames += 1
                message = None
                if sample.key == input_key or sample.key in viz_recorded:
                    stream = viz_recorded.get(sample.key, input_stream)
                    try:
                        message = registry.decode(keys.stream(stream).type_name, sample.payload)
                    except ValueError as exc:
                        report.decode_errors += 1
                        log.warning("undecodable %s at log time %d: %s", sample.key, sample.log_time_ns, exc)
                if message is not None:
                    if chain and sample.key == input_key:
                        run_chain(message, sample.log_time_ns, sample.publish_time_ns)
                    if sample.key in viz_recorded:
                        viz_input(viz_recorded[sample.key], message, sample.log_time_ns, sample.publish_time_ns)
                if viz_pending:
                    run_viz()
                pending += 1
                if pending >= 512:
                    bar.update(pending)
                    pending = 0
            bar.update(pending)
        finally:
            bar.close()
        for name, core in cores.items():
            tally = tallies[name]
            if name in ("ffnn", "pose"):
                tally.details = {k: v for k, v in core.counters.as_dict().items() if k not in ("frames", "out")}
            elif name == "shape":
                tally.details = {"rejected": core.rejected}
            elif name == "skin":
                tally.details = {"skipped_rate_limit": core.skipped, "rejected": getattr(core, "rejected", 0),
                                 "vertices": int(core.rig.rest_positions_mm.shape[0])}
            elif name == "viz":
                tally.details = core.outcome_counts
        report.written_new = dict(written_new)
        stats = {"received_total": str(report.messages_read), "written_total": str(writer.written_total),
                 "dropped_total": str(report.refused_type_change),
                 "dropped_type_change": str(report.refused_type_change),
                 "copied": str(report.copied), "input_frames": str(report.input_frames),
                 "decode_errors": str(report.decode_errors),
                 "reprocess": json.dumps({n: t.as_dict() for n, t in tallies.items()})}
        for stream, n in written_new.items():
            stats[f"written.{out_keys[stream]}"] = str(n)
        report.files = writer.finish(stats)
        writer = None
        report.seconds = time.perf_counter() - t_start
        return report
    except BaseException:
        if writer is not None:
            _discard(writer)
        raise
    finally:
        timeline.close()


def _discard(writer: SessionWriter) -> None:
    """A failed or interrupted run leaves no half-written output behind (it can be redone)."""
    active_path = writer.current_path
    try:
        files = writer.finish({"aborted": "true"})
    except Exception:
        files = []
    for p in [*files, *([active_path] if active_path is not None else [])]:
        try:
            Path(p).unlink(missing_ok=True)
        except OSError:
            pass
