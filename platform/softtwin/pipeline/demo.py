"""`softtwin demo`: the calibration loop (`softtwin.pipeline.demo_loop`, unless a model is given),
then virtual actuator -> all stages -> recorded -> summary.

Everything runs in one process on one Zenoh session (an embedded peer, so
other softtwin commands on this machine see the same keys while it runs); the robot's
source -> ffnn -> shape chain is fused (``softtwin.pipeline.fused``) and the summary gives its
sensor -> armature latency as published, beside what a subscriber in this process receives.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from softtwin import keys
from softtwin.bus.session import BusConfig, open_session
from softtwin.errors import ConfigError
from softtwin.model.calibrate import card_path_for
from softtwin.msgs import SchemaRegistry
from softtwin.pipeline.demo_loop import format_loop
from softtwin.pipeline.evaluation import TruthComparison
from softtwin.pipeline.model_setup import ensure_model
from softtwin.pipeline.runner import Pipeline, PipelineConfig, drain, stage_summary
from softtwin.profiles import RobotProfile
from softtwin.record.recorder import Recorder, RecorderConfig
from softtwin.record.writer import WriterConfig
from softtwin.skin.gltf import rig_to_glb_bytes


@dataclass(frozen=True)
class DemoConfig:
    duration_s: float = 20.0
    output: Path = Path("recordings/demo.mcap")

    def __post_init__(self) -> None:
        if not 0 < self.duration_s <= 24 * 3600:
            raise ConfigError("--duration must be between 0 and 86400 s")


def _attachments(profile: RobotProfile, model: Path, rig) -> list[tuple[str, str, bytes]]:

    out = [(model.name, "application/onnx", model.read_bytes()),
           (f"{profile.name}-rig.glb", "model/gltf-binary", rig_to_glb_bytes(rig))]
    card = card_path_for(model)
    if card.exists():
        out.append((card.name, "application/json", card.read_bytes()))
    if profile.source_path is not None and Path(profile.source_path).exists():
        out.append((f"{profile.name}.toml", "application/toml", Path(profile.source_path).read_bytes()))
    return out


def _camera_attachment(camera_model) -> list[tuple[str, str, bytes]]:
    """The footage stage's camera model as `camera_model.json`, so a recording maps its pixels to mm."""
    if camera_model is None:
        return []
    # lazy: pulls in cv2
    from softtwin.camera.model import ATTACHMENT_NAME, MEDIA_TYPE
    return [(ATTACHMENT_NAME, MEDIA_TYPE, camera_model.to_json().encode())]


def _camera_metadata(camera_model) -> dict[str, str]:
    return {} if camera_model is None else {"camera_model": camera_model.to_json()}


def run_demo_session(profile: RobotProfile, robot: str, config: PipelineConfig, demo: DemoConfig, bus: BusConfig,
                     metadata: dict[str, str], say=print, stop: threading.Event | None = None) -> dict:
    stop = stop or threading.Event()
    model, card = ensure_model(profile, config.model_path, seed=config.seed, say=say)
    registry = SchemaRegistry.default()
    session = open_session(bus)
    try:
        pipeline = Pipeline(session, profile, robot, registry, config)
        rig = pipeline.cores["skin"].rig
        rec_config = RecorderConfig(writer=WriterConfig(output=demo.output), keyexprs=(keys.robot_keys(robot),))
        recorder = Recorder(session, rec_config, registry,
                            session_metadata={**metadata, "profile": profile.name, "robot": robot,
                                              "pipeline": json.dumps({"source": config.source, "model": str(model),
                                                                      "mesh_vertices": config.mesh_vertices}),
                                              **_camera_metadata(pipeline.camera_model)},
                            attachments=_attachments(profile, model, rig) + _camera_attachment(pipeline.camera_model))
        evaluation = TruthComparison(session, robot, registry)
        say(f"demo: {profile.name} as {robot}, {demo.duration_s:g} s, recording to {demo.output}")
        t0 = time.monotonic()
        pipeline.start()
        tty = sys.stderr.isatty()
        while not stop.wait(0.5):
            elapsed = time.monotonic() - t0
            if tty:
                print(f"\r  {elapsed:5.1f} / {demo.duration_s:g} s  recorded {recorder.status()['written']} messages",
                      end="", file=sys.stderr, flush=True)
            if elapsed >= demo.duration_s:
                break
        if tty:
            print(file=sys.stderr)
        elapsed = time.monotonic() - t0
        source = pipeline.source
        pipeline.stop_source()   # its thread has ended (and the fused chain on it): its counts are final
        source_summary = source.counters.run_summary() if source else {}
        drain([pipeline], quiet_s=0.5)
        stages = [{"stage": "source", **source_summary}] + [stage_summary(n) for n in pipeline.stages]
        fused = pipeline.chain.latency_summary() if pipeline.chain is not None else {}
        if fused:
            fused["stages"] = list(pipeline.chain.names)
        ffnn = pipeline.cores.get("ffnn")
        quality = evaluation.summary()
        evaluation.close()
        pipeline.close()
        result = recorder.stop()
        rec_stats = recorder.stats()
    finally:
        session.close()
    for s in stages:
        s["rate_hz"] = s.get("out", 0) / max(elapsed, 1e-9)
    return {
        "profile": profile.name, "robot": robot, "duration_s": elapsed, "stages": stages,
        "ffnn_rejected": ffnn.counters.as_dict() if ffnn is not None else {},
        "quality": quality, "fused": fused, "model": str(model),
        "model_card_test": card.get("errors", {}).get("test", {}) if card else {},
        "model_card_holdout": card.get("holdout", {}) if card else {},
        "recording": {"files": result.get("files", []), "written": int(rec_stats["written_total"]),
                      "dropped": int(rec_stats["dropped_total"]), "error": result.get("error")},
    }


def format_summary(s: dict) -> str:
    lines = [f"softtwin demo: {s['profile']} as {s['robot']}, {s['duration_s']:.1f} s", "",
             f"{'stage':<8} {'rate Hz':>8} {'in':>7} {'out':>7} {'dropped':>8} {'step p50':>10} {'step p99':>10}"]
    for st in s["stages"]:
        lines.append(f"{st['stage']:<8} {st['rate_hz']:>8.1f} {st.get('in', 0):>7} {st.get('out', 0):>7} "
                     f"{st.get('dropped', 0) + st.get('decode_errors', 0):>8} {st.get('step_p50_us', 0):>8.1f}us "
                     f"{st.get('step_p99_us', 0):>8.1f}us")
    q = s["quality"]
    lines.append("")
    f = s.get("fused") or {}
    if f.get("n"):
        lines.append(f"sensor -> armature published (fused chain {' -> '.join(f['stages'])}, one thread): "
                     f"p50 {f['p50_us']:.0f} us, p99 {f['p99_us']:.0f} us")
    if "latency_p50_us" in q:
        lines.append(f"sensor -> armature received by a subscriber in this process: p50 {q['latency_p50_us']:.0f} us, "
                     f"p99 {q['latency_p99_us']:.0f} us")
    if "marker_rmse_mm" in q:
        lines.append(f"marker error vs virtual truth ({q['pairs_markers']} frames): RMSE {q['marker_rmse_mm']:.3f} mm, "
                     f"p95 {q['marker_p95_mm']:.3f} mm, tip RMSE {q['tip_rmse_mm']:.3f} mm")
    if "bone_rmse_mm" in q:
        lines.append(f"bone position error vs virtual truth: RMSE {q['bone_rmse_mm']:.3f} mm, "
                     f"p95 {q['bone_p95_mm']:.3f} mm")
    rej = s.get("ffnn_rejected", {})
    if rej.get("out_of_range"):
        lines.append(f"sensor frames rejected as outliers by ffnn: {rej['out_of_range']}")
    rec = s["recording"]
    lines.append(f"recording: {', '.join(rec['files'])} ({rec['written']} messages, {rec['dropped']} dropped)"
                 + (f"  ERROR {rec['error']}" if rec.get("error") else ""))
    hold = s.get("model_card_holdout", {}).get("all", {})
    if hold:
        lines.append(f"model card, {s['model_card_holdout'].get('n')} held-out configurations "
                     f"({s['model_card_holdout'].get('contact_samples')} in contact): marker RMSE "
                     f"{hold.get('marker_rmse_mm_overall', float('nan')):.3f} mm, bone RMSE "
                     f"{hold.get('bone_rmse_mm_overall', float('nan')):.3f} mm")
    lines.append(f"model: {s['model']}")
    if "loop" in s:

        lines += [""] + format_loop(s["loop"])
    return "\n".join(lines)
