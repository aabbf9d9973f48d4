"""`softtwin session --profile bellows-finger`: a recorded calibration session of the colour-sensor actuator.

For each configuration of the plan (:mod:`softtwin.station.configurations`) the loop sends the
obstacle angle ``A`` and the pressure ``P`` to the actuator board, publishes them on
``actuator/setpoint`` (``sample_index`` = the configuration, ``phase`` 0 when commanded, 1 when
settled), then samples the sensor board on a fixed grid of the monotonic clock (as the
flex-finger session: a late tick is not made up) until the sensors have settled
(:class:`~softtwin.station.configurations.SettleDetector`, bounded by ``max_s``) and for
``hold_s`` more. Every sample goes out on ``sensors/raw`` stamped with the host time just
before its request; every ``camera_every``-th one is handed to the footage thread, which
renders the virtual camera (or takes a real camera's latest frame), runs the footage core with
the camera model and publishes ``camera/image``, ``footage/markers`` and
``footage/markers_mm`` with the sample's stamp. Without a port the virtual rig stands in
(:mod:`softtwin.station.virtual_bellows`) and its exact state goes out on ``truth/markers``
and ``truth/armature``, so footage labels can be checked against the truth.

Everything is recorded by the in-process recorder; the file is finalized however the session
ends (all configurations done, SIGINT/SIGTERM, or ``max_failures`` failed requests in a row).
"""

from __future__ import annotations

import json
import math
import queue
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from softtwin import keys
from softtwin.acquisition.actuator_board import ActuatorBoard
from softtwin.acquisition.board import SensorBoard
from softtwin.acquisition.board_protocol import BoardProtocol, Frame
from softtwin.bus.publisher import StreamPublisher, close_publishers
from softtwin.bus.robot_claim import RobotClaim
from softtwin.errors import ConfigError
from softtwin.ids import validate_robot_id
from softtwin.msgs import header
from softtwin.record.recorder import Recorder, RecorderConfig
from softtwin.record.writer import WriterConfig
from softtwin.station.cameras import open_device_camera, parse_camera
from softtwin.station.configurations import PlanConfig, SettleConfig, SettleDetector, plan
from softtwin.station.session import jitter_stats, sleep_until
from softtwin.station.virtual_bellows import VirtualBellowsRig

SETPOINT_CHANNELS = ("pressure_setpoint", "angle_deg", "phase")
PHASE_COMMANDED, PHASE_SETTLED = 0, 1


@dataclass(frozen=True)
class CalibrationSessionConfig:
    output: Path = Path("recordings/calibration.mcap")
    port: str | None = None                 # the sensor board; None: the virtual rig
    actuator_port: str | None = None        # the actuator board (needed with port)
    camera: str = "sim"                     # sim | device:N
    camera_model_json: str | None = None    # required for a real camera; the virtual camera's otherwise
    render_blur_px: float = 0.8             # the virtual camera's lens blur (Gaussian SD, px): camera.lab.LabConfig's
    rate_hz: float = 20.0
    camera_every: int = 2                   # a frame every N-th sample
    plan: PlanConfig = field(default_factory=PlanConfig)
    settle: SettleConfig = field(default_factory=SettleConfig)
    timeout_s: float = 0.04
    max_failures: int = 20
    seed: int = 0
    footage_queue: int = 8

    def __post_init__(self) -> None:
        if not 0 < self.rate_hz <= 100:
            raise ConfigError(f"the sampling rate must be in (0, 100] Hz, got {self.rate_hz}")
        if not 0 < self.timeout_s < 1.0 / self.rate_hz:
            raise ConfigError(f"the board timeout {self.timeout_s} s must be shorter than a period "
                             f"({1.0 / self.rate_hz:g} s)")
        if self.camera_every < 1 or self.max_failures < 1 or self.footage_queue < 1:
            raise ConfigError("camera_every, max_failures and footage_queue must be at least 1")
        if (self.port is None) != (self.actuator_port is None):
            raise ConfigError("a real rig needs both --port (sensor board) and --actuator-port (actuator board)")
        if self.camera == "sim" and self.port is not None:
            raise ConfigError("--camera sim renders the virtual rig; with --port use --camera device:N")
        if self.camera != "sim" and not self.camera.startswith("device:"):
            raise ConfigError(f"a calibration session needs a camera: sim or device:N, got {self.camera!r}")
        if self.camera != "sim" and self.camera_model_json is None:
            raise ConfigError("footage/markers_mm needs the camera's model: pass --camera-model CAM.json "
                             "(made by `softtwin camera model`)")

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz


class FootageThread:
    """Frames off the sampling loop: render (virtual camera) or take a JPEG, extract markers, publish.

    cv2 releases the GIL in the heavy parts; at most ``max_pending`` jobs wait, more are dropped
    and counted, so a slow machine loses frames, never the sampling grid."""

    def __init__(self, pubs: dict, profile, camera_model, render: bool, seed: int, max_pending: int,
                 blur_px: float = 0.0) -> None:
        # lazy: pulls in cv2
        from softtwin.footage.stage import FootageCore, MmConfig

        self.core = FootageCore(camera_model=camera_model, mm=MmConfig.from_profile(profile))
        self._renderer = None
        if render:
            # lazy: pulls in cv2
            from softtwin.sim.camera import CameraConfig, CameraRenderer, encode_jpeg

            self._renderer = CameraRenderer(CameraConfig(blur_sigma_px=blur_px), seed=seed)
            self._encode = encode_jpeg
        self._pubs = pubs
        self.submitted = self.completed = self.dropped = self.failed = 0
        self._q: queue.Queue = queue.Queue(maxsize=max_pending)
        self._thread = threading.Thread(target=self._run, name="calibration-footage", daemon=True)
        self._thread.start()

    def submit(self, stamp_ns: int, sample=None, jpeg: bytes | None = None) -> None:
        try:
            self._q.put_nowait((stamp_ns, sample, jpeg))
            self.submitted += 1
        except queue.Full:
            self.dropped += 1

    def _run(self) -> None:
        while True:
            job = self._q.get()
            if job is None:
                return
            stamp_ns, sample, jpeg = job
            try:
                if jpeg is None:
                    jpeg = self._encode(self._renderer.render_sample(sample).image, 90)
                image = {"header": header(stamp_ns, "camera"), "format": "jpeg", "data": jpeg}
                self._pubs["camera/image"].put(image)
                for stream, msg in (self.core.step(image) or {}).items():
                    self._pubs[stream].put(msg)
                self.completed += 1
            except Exception:  # noqa: BLE001 - one bad frame must not end the camera
                self.failed += 1

    def finish(self, timeout_s: float = 10.0) -> None:
        """Let the queued frames through, then stop (idempotent)."""
        if self._thread.is_alive():
            try:
                self._q.put(None, timeout=timeout_s)
            except queue.Full:
                return
            self._thread.join(timeout=timeout_s)


class CalibrationSession:
    """One recorded calibration session; :meth:`run` blocks until it ends and returns the summary."""

    def __init__(self, session, profile, robot: str, config: CalibrationSessionConfig, registry,
                 metadata: dict[str, str] | None = None) -> None:
        # lazy: pulls in cv2
        from softtwin.camera.model import CameraModel

        # lazy: pulls in scipy
        from softtwin.sources.live import TruthMessages, sensor_frame

        profile.require_bellows("a calibration session")
        validate_robot_id(robot)
        self.profile, self.robot, self.config = profile, robot, config
        self.rig = self.sensors = self.actuator = self.camera = self.footage = self.recorder = None
        self._pubs: dict = {}
        self._frame = sensor_frame(profile, 0, 0, np.zeros(profile.sensors.n_inputs), "")
        self._truth = TruthMessages(profile)
        self._claim = None
        try:
            self._claim = RobotClaim(session, robot, "session")
            if config.port is None:

                self.rig = VirtualBellowsRig(profile, seed=config.seed)
                sensor_port, actuator_port = self.rig.sensor_port, self.rig.actuator_port
            else:
                sensor_port, actuator_port = config.port, config.actuator_port
            self.source = f"board:{config.port or 'virtual'}"
            self._frame["source"] = self.source
            # not from_profile: its warning is about the profile's 100 Hz, this loop runs at rate_hz
            self.sensors = SensorBoard(sensor_port, BoardProtocol.from_profile(profile))
            if not self.sensors.open():
                raise OSError(f"cannot open the sensor board at {sensor_port}")
            self.actuator = ActuatorBoard(actuator_port, baud=profile.serial.baud,
                                          line_ending=profile.serial.line_ending, timeout_s=0.5)
            if not self.actuator.open():
                raise OSError(self.actuator.open_error)
            if config.camera_model_json is not None:
                camera_model = CameraModel.from_json(config.camera_model_json, source="--camera-model")
            else:
                camera_model = CameraModel.for_sim()
            self.camera_model_json = camera_model.to_json()
            if config.camera != "sim":

                self.camera = open_device_camera(parse_camera(config.camera)[1])
            names = ["sensors/raw", "actuator/setpoint", "camera/image", "footage/markers", "footage/markers_mm"]
            if self.rig is not None:
                names += ["truth/markers", "truth/armature", "truth/state"]
            self._pubs = {n: StreamPublisher(session, keys.data_key(robot, n), keys.stream(n).type_name, registry)
                          for n in names}
            self.footage = FootageThread(self._pubs, profile, camera_model, render=self.rig is not None,
                                         seed=config.seed, max_pending=config.footage_queue,
                                         blur_px=config.render_blur_px)
            self.recorder = Recorder(session, RecorderConfig(writer=WriterConfig(output=config.output),
                                                             keyexprs=(keys.robot_keys(robot),)),
                                     registry, session_metadata=self._metadata(metadata or {}),
                                     attachments=self._attachments())
        except BaseException:
            self.close()
            raise
        self.configurations = plan(config.plan)
        self.settle = SettleDetector(profile.sensors.range_counts, config.settle)

    def _metadata(self, extra: dict[str, str]) -> dict[str, str]:
        c = self.config
        calibration = {"source": self.source, "rate_hz": c.rate_hz, "camera": c.camera,
                       "camera_every": c.camera_every, "plan": asdict(c.plan), "settle": asdict(c.settle),
                       "seed": c.seed, "stamp": "host CLOCK_REALTIME just before the sensor request was written"}
        if self.rig is not None:
            calibration["virtual_rig"] = asdict(self.rig.config)
            calibration["unit_seed"] = self.rig.actuator.config.bend.unit_seed
        pipeline = {"source": "calibration-session", "virtual": self.rig is not None}
        return {**extra, "profile": self.profile.name, "robot": self.robot, "calibration": json.dumps(calibration),
                "pipeline": json.dumps(pipeline), "camera_model": self.camera_model_json}

    def _attachments(self) -> list[tuple[str, str, bytes]]:
        # lazy: pulls in cv2
        from softtwin.camera.model import ATTACHMENT_NAME, MEDIA_TYPE

        out = [(ATTACHMENT_NAME, MEDIA_TYPE, self.camera_model_json.encode())]
        src = self.profile.source_path
        if src is not None and Path(src).exists():
            out.append((f"{self.profile.name}.toml", "application/toml", Path(src).read_bytes()))
        return out

    # --- the loop ----------------------------------------------------------------------------------
    def run(self, should_stop: Callable[[], bool] = lambda: False,
            progress: Callable[[dict], None] | None = None) -> dict:

        c, s = self.config, self.config.settle
        attempts: list[int] = []
        settle_s: list[float] = []
        unsettled = samples = skipped = tick = fails = 0
        ended = "all configurations done"
        t0 = time.monotonic() + c.period_s
        next_progress = t0
        last: dict = {}
        done = 0
        for cfg in self.configurations:
            if should_stop():
                ended = "interrupted"
                break
            self.actuator.command("A", cfg.angle_deg)
            self.actuator.command("P", cfg.pressure)
            if self.actuator.counters.consecutive_failures >= c.max_failures:
                ended = "actuator board stopped answering"
                break
            self._setpoint(cfg, PHASE_COMMANDED)
            self.settle.reset()
            started = time.monotonic()
            hold_until = None
            while True:
                if should_stop():
                    ended = "interrupted"
                    break
                sleep_until(t0 + tick * c.period_s)
                result = self.sensors.read_frame()
                attempts.append(result.stamp_ns)
                if isinstance(result, Frame):
                    self._publish_sample(result, tick, due=samples % c.camera_every == 0)
                    samples += 1
                    change = self.settle.update(result.counts)
                    now = time.monotonic()
                    if hold_until is None and now - started >= s.min_s and self.settle.settled(change):
                        settle_s.append(now - started)
                        hold_until = now + s.hold_s
                        self._setpoint(cfg, PHASE_SETTLED)
                    fails = 0
                else:
                    fails += 1
                    if fails >= c.max_failures:
                        ended = "sensor board stopped answering"
                        break
                tick += 1
                behind = int((time.monotonic() - t0) / c.period_s) - tick
                if behind > 0:
                    tick += behind
                    skipped += behind
                now = time.monotonic()
                if hold_until is None and now - started >= s.max_s:
                    unsettled += 1
                    hold_until = now + s.hold_s
                if progress is not None and now >= next_progress:
                    next_progress = now + 1.0
                    last.update(configuration=cfg.index + 1, configurations=len(self.configurations),
                                pressure=cfg.pressure, angle_deg=cfg.angle_deg, samples=samples,
                                errors=self.sensors.counters.dropped, frames=self.footage.completed,
                                elapsed_s=now - t0 + c.period_s)
                    progress(dict(last))
                if hold_until is not None and now >= hold_until:
                    break
            if ended != "all configurations done":
                break
            done += 1
        self.footage.finish()
        return self._summary(ended, done, samples, attempts, settle_s, unsettled, skipped)

    def _setpoint(self, cfg, phase: int) -> None:
        self._pubs["actuator/setpoint"].put({
            "header": header(time.time_ns(), "base"), "source": self.source, "sample_index": cfg.index,
            "channel_names": list(SETPOINT_CHANNELS), "units": ["board", "deg", "1"],
            "values": np.array([cfg.pressure, cfg.angle_deg, phase], dtype=np.float64)})

    def _publish_sample(self, frame, tick: int, due: bool) -> None:
        """`due`: this sample gets a camera frame (every camera_every-th sample, not tick: a skipped
        tick must not leave a sample between two frames farther apart than the pairing tolerance)."""
        hdr = header(frame.stamp_ns, "base")
        self._pubs["sensors/raw"].put({**self._frame, "header": hdr, "sample_index": tick,
                                       "values": frame.counts.astype(np.float64)})
        if self.rig is not None:
            sample = self.rig.take_sample()
            if sample is None:
                return
            for name, msg in self._truth(sample, hdr).items():
                self._pubs[name].put(msg)
            if due:
                self.footage.submit(frame.stamp_ns, sample=sample)
        elif due:
            jpeg = self.camera.frame(frame.stamp_ns)
            if jpeg is not None:
                self.footage.submit(frame.stamp_ns, jpeg=jpeg)

    def _summary(self, ended, done, samples, attempts, settle_s, unsettled, skipped) -> dict:
        f = self.footage
        fc = f.core.counters
        settle = np.asarray(settle_s)
        return {
            "ended": ended, "source": self.source, "robot": self.robot, "profile": self.profile.name,
            "configurations": {"planned": len(self.configurations), "done": done, "kind": self.config.plan.kind,
                               "settled": int(settle.size), "not_settled_within_max": unsettled,
                               "settle_p50_s": float(np.median(settle)) if settle.size else math.nan,
                               "settle_max_s": float(settle.max()) if settle.size else math.nan},
            "requests": len(attempts), "samples": samples, "skipped_ticks": skipped,
            "sensor_board": {**self.sensors.counters.snapshot(), "by_reason": self.sensors.counters.by_reason()},
            "actuator_board": asdict(self.actuator.counters),
            "timing": jitter_stats(attempts, self.config.period_s),
            "duration_s": (attempts[-1] - attempts[0]) / 1e9 if len(attempts) > 1 else 0.0,
            "camera": {"frames": f.completed, "dropped": f.dropped, "failed": f.failed},
            "footage": {"frames": fc.frames, "with_markers": fc.out, "no_markers": fc.no_markers,
                        "in_mm": fc.out_mm, "incomplete_mm": fc.incomplete_mm, "size_mismatch": fc.size_mismatch},
        }

    def close(self) -> dict:
        """Stop the recorder (the file is finalized), then the publishers, the camera and the boards."""
        result: dict = {}
        if self.footage is not None:
            self.footage.finish(timeout_s=2.0)
            self.footage = None
        if self.recorder is not None:
            result = self.recorder.stop()
            result["stats"] = self.recorder.stats()
            self.recorder = None
        close_publishers(self._pubs.values())
        self._pubs = {}
        for part in ("camera", "sensors", "actuator", "rig"):
            obj = getattr(self, part, None)
            if obj is not None:
                obj.close()
                setattr(self, part, None)
        if self._claim is not None:
            self._claim.close()
            self._claim = None
        return result
