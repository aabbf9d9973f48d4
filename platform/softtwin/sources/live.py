"""Sources: the virtual actuator and the serial sensor board, publishing on the robot's keys.

Each source stamps a sample with its acquisition time (CLOCK_REALTIME when
the sample is taken) and every later stage keeps that stamp. In one process the robot's
fused chain is handed each `sensors/raw` frame (`fuse`), on the source's thread, with the put of
the frame, which the chain runs right after the armature is out; the source's own step time
leaves the chain's out.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from typing import Callable

import numpy as np

from softtwin import keys
from softtwin.acquisition.board import SensorBoard
from softtwin.acquisition.board_protocol import Frame
from softtwin.bus.diagnostics import StageCounters
from softtwin.bus.publisher import StreamPublisher
from softtwin.msgs import header
from softtwin.profiles import RobotProfile
from softtwin.shape.stage import armature_message
from softtwin.sim.actuator import VirtualActuator
from softtwin.sim.profile_config import sim_config
from softtwin.sources.pacer import PacedLoop, Pacer
from softtwin.sources.sim_camera import SimCameraThread

log = logging.getLogger(__name__)


def sensor_frame(profile: RobotProfile, t_ns: int, index: int, values: np.ndarray, source: str) -> dict:
    names = profile.sensors.channel_names
    return {"header": header(t_ns, "base"), "source": source, "sample_index": index, "channel_names": names,
            "units": ["count"] * len(names), "values": np.asarray(values, dtype=np.float64)}


STATE_CHANNELS = ("contact", "contact_force_n", "load_n", "bend_fraction", "temperature_c", "unit")
"""`truth/state`: what makes a frame hard, for scoring by difficulty (free, load, contact, extreme).
`bend_fraction` is the total bend over the design's maximum (n_bellows x max bend per bellow); `unit` the
print's seed (`softtwin run --unit`), so a recording of another unit than the calibrated one is scored apart."""


class TruthMessages:
    """Builds the ground-truth messages of virtual-actuator samples; the parts that do not change
    from sample to sample (ids, names, parents, empty arrays) are made once."""

    def __init__(self, profile: RobotProfile) -> None:
        hdr = header(0, "base")
        self._markers = {"header": hdr, "source": "sim", "units": "mm", "dims": 2,
                         "ids": np.arange(profile.markers.count, dtype=np.uint32),
                         "positions": np.zeros(0), "confidence": np.zeros(0, dtype=np.float32)}
        self._armature = armature_message(hdr, profile, np.zeros((0, 3)), np.zeros((0, 4)))
        self._state = {"header": hdr, "source": "sim", "sample_index": 0, "channel_names": list(STATE_CHANNELS),
                       "units": ["1", "N", "N", "1", "degC", "1"], "values": np.zeros(len(STATE_CHANNELS))}
        act = profile.actuator
        self._max_bend_rad = act.bellows * act.max_bend_rad_per_bellow

    def __call__(self, sample, hdr: dict | None = None) -> dict[str, dict]:
        """`hdr`: the sample's header when the caller has made it already."""
        hdr = header(sample.t_ns, "base") if hdr is None else hdr
        positions, quats = [], []
        sin, cos = math.sin, math.cos
        for x, y, heading in np.asarray(sample.bone_poses, dtype=np.float64).tolist():
            half = heading / 2
            positions.append((x, y, 0.0))
            quats.append((0.0, 0.0, sin(half), cos(half)))
        markers = {**self._markers, "header": hdr,
                   "positions": np.asarray(sample.markers_mm, dtype=np.float64).ravel()}
        armature = {**self._armature, "header": hdr, "positions_mm": np.array(positions).reshape(-1, 3),
                    "orientations_xyzw": np.array(quats).reshape(-1, 4)}
        shape, load = getattr(sample, "_shape", None), getattr(sample, "load", None)
        state = {**self._state, "header": hdr, "values": np.array([
            1.0 if sample.contact else 0.0, float(getattr(shape, "contact_force_n", 0.0) or 0.0),
            float(load.total_n) if load is not None else 0.0,
            float(np.sum(sample.bellow_angles_rad)) / self._max_bend_rad,
            float(getattr(sample, "temperature_c", 0.0)), float(getattr(sample, "unit", -1))])}
        return {"truth/markers": markers, "truth/armature": armature, "truth/state": state}


def truth_messages(profile: RobotProfile, sample) -> dict[str, dict]:
    """Ground truth of a virtual-actuator sample: markers and bone poses in the base frame."""
    return TruthMessages(profile)(sample)


class SimSource:
    """The virtual actuator at the profile's sensor rate, its ground truth, and camera frames."""

    def __init__(self, session, profile: RobotProfile, robot: str, registry, seed: int = 0,
                 rate_hz: float | None = None, camera_fps: float = 0.0,
                 on_sample: Callable[[object], None] | None = None, camera_blur_px: float = 0.0,
                 unit: int | None = None) -> None:

        self.profile = profile
        self.rate_hz = rate_hz or profile.sensor_rate_hz
        config = None if unit is None else sim_config(profile).for_unit(unit)
        self.actuator = VirtualActuator(profile, seed=seed, config=config)
        self.counters = StageCounters("source", robot)
        self._on_sample = on_sample
        self._downstream: Callable[[dict, Callable[[], object]], None] | None = None
        self._truth = TruthMessages(profile)
        self._frame = sensor_frame(profile, 0, 0, np.zeros(profile.sensors.n_inputs), "sim")  # names, units: once
        self._pubs = {name: StreamPublisher(session, keys.data_key(robot, name), keys.stream(name).type_name, registry)
                      for name in ("sensors/raw", "truth/markers", "truth/armature", "truth/state")}
        self._camera = None
        if camera_fps > 0:
            # lazy: pulls in cv2
            from softtwin.sim.camera import CameraConfig, CameraRenderer, FrameClock, encode_jpeg

            self._pubs["camera/image"] = pub = StreamPublisher(session, keys.data_key(robot, "camera/image"),
                                                               keys.stream("camera/image").type_name, registry)
            self._clock = FrameClock(camera_fps)
            self._camera = SimCameraThread(CameraRenderer(CameraConfig(blur_sigma_px=camera_blur_px), seed=seed),
                                           encode_jpeg, pub.put)
        self._loop = PacedLoop(self.rate_hz, self._tick, "sim-source")

    def _tick(self, i: int) -> None:
        sample = self.actuator.step_auto(1.0 / self.rate_hz, clock_ns=time.time_ns)
        t_ns = sample.t_ns
        self.counters.record_in()
        t0 = time.perf_counter_ns()
        hdr = header(t_ns, "base")
        sensors = {**self._frame, "header": hdr, "sample_index": i, "values": sample.counts.astype(np.float64)}
        chain_ns = self._run_chain(sensors)
        for name, msg in self._truth(sample, hdr).items():
            self._pubs[name].put(msg)
        if self._camera is not None and self._clock.due(t_ns):
            self._camera.submit(sample)
        self.counters.record_out((time.perf_counter_ns() - t0 - chain_ns) / 1e3, None)
        if self._on_sample is not None:
            self._on_sample(sample)

    def fuse(self, downstream: Callable[[dict, Callable[[], object]], None]) -> None:
        """Hand each `sensors/raw` frame to `downstream(frame, publish)` (the fused chain) on this thread;
        it calls `publish` (the frame's put) once the armature is out."""
        self._downstream = downstream

    def _run_chain(self, frame: dict) -> int:
        """Publish `frame` through the fused chain (or alone); the ns the chain's part took (its steps and
        outputs, not the source's own put)."""
        pub = self._pubs["sensors/raw"]
        if self._downstream is None:
            pub.put(frame)
            return 0
        own = [0]

        def publish() -> None:
            t = time.perf_counter_ns()
            pub.put(frame)
            own[0] = time.perf_counter_ns() - t

        t0 = time.perf_counter_ns()
        self._downstream(frame, publish)
        return time.perf_counter_ns() - t0 - own[0]

    def summary(self) -> dict:
        """The source's counters, and the virtual camera's frames (submitted, published, dropped, failed)."""
        out = self.counters.run_summary()
        if self._camera is not None:
            out["camera_frames"] = self._camera.counts()
        return out

    def stagger(self, phase: float) -> None:
        """Tick `phase` (0-1) of a period after the start: the robots of one process do not all wake
        at once and queue for the one interpreter lock."""
        self._loop.phase = phase % 1.0

    def start(self, pacer: Pacer | None = None) -> None:
        """Tick on `pacer` (shared by the robots of a process), else on a thread of its own."""
        self._loop.start(pacer)

    def close(self) -> None:
        self._loop.stop()
        if self._camera is not None:
            self._camera.close()
        for pub in self._pubs.values():
            pub.close()


class SerialSource:
    """The 2018 sensor board over serial: request, read, publish; bad frames counted and dropped."""

    def __init__(self, session, profile: RobotProfile, robot: str, registry, url: str,
                 rate_hz: float | None = None) -> None:

        self.profile = profile
        self.url = url
        self._frame_type = Frame
        self.board = SensorBoard.from_profile(url, profile)
        self.counters = StageCounters("source", robot)
        self._pub = StreamPublisher(session, keys.data_key(robot, "sensors/raw"), keys.stream("sensors/raw").type_name,
                                    registry)
        self._index = 0
        self._downstream: Callable[[dict, Callable[[], object]], None] | None = None
        self._stop = threading.Event()
        self._period = 1.0 / rate_hz if rate_hz else 0.0
        self._thread = threading.Thread(target=self._run, name="serial-source", daemon=True)

    def _run(self) -> None:
        next_t = time.perf_counter()
        while not self._stop.is_set():
            t_ns = time.time_ns()
            result = self.board.read_frame()
            self.counters.record_in()
            if isinstance(result, self._frame_type):
                t0 = time.perf_counter_ns()
                frame = sensor_frame(self.profile, t_ns, self._index, result.counts, f"serial:{self.url}")
                self._index += 1
                if self._downstream is None:
                    self._pub.put(frame)
                    self.counters.record_out((time.perf_counter_ns() - t0) / 1e3, None)
                else:
                    try:
                        self._downstream(frame, lambda frame=frame: self._pub.put(frame))
                    except Exception:
                        log.exception("fused chain failed")
                    self.counters.record_out(0.0, None)
            else:
                self.counters.record_drop()
            if self._period:
                next_t += self._period
                delay = next_t - time.perf_counter()
                if delay > 0:
                    self._stop.wait(delay)
                else:
                    next_t = time.perf_counter()

    def fuse(self, downstream: Callable[[dict, Callable[[], object]], None]) -> None:
        """Hand each `sensors/raw` frame to `downstream(frame, publish)` (the fused chain) on this thread;
        it calls `publish` (the frame's put) once the armature is out."""
        self._downstream = downstream

    def start(self) -> None:
        self._thread.start()

    def close(self) -> None:
        """Stop the reader, then close the port: the frame in flight is read and published, not dropped."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5)
        self.board.close()
        self._pub.close()


class CameraSource:
    """Frames of a camera device (`device:N`) or a video file (`video:FILE`, at its own pace, the
    first frame stamped at start) on `camera/image`, from a thread; see softtwin.camera.capture.
    The capture is opened here, so a missing device or a bad file fails before anything runs."""

    def __init__(self, session, robot: str, registry, spec: str, fps: float | None = None) -> None:
        # lazy: pulls in cv2
        from softtwin.camera import capture

        self._capture = capture
        capture.quiet_video_logs()
        kind, _, arg = spec.partition(":")
        if kind == "device":
            try:
                index = int(arg)
            except ValueError:
                raise capture.CaptureError(f"--camera device:N needs a device number, got {spec!r}") from None
            self._cap = capture.open_device(index, fps=fps)
        elif kind == "video" and arg:
            self._cap, _raw = capture.open_video(arg)
        else:
            raise capture.CaptureError(f"--camera must be device:N or video:FILE, got {spec!r}")
        self.kind = kind
        self.fps = fps
        self.stats = capture.CaptureStats()
        self.counters = StageCounters("camera", robot)
        self._pub = StreamPublisher(session, keys.data_key(robot, "camera/image"),
                                    keys.stream("camera/image").type_name, registry)
        self._stop = threading.Event()
        self.finished = threading.Event()
        self._thread = threading.Thread(target=self._run, name="camera-source", daemon=True)

    def _frames(self):
        c = self._capture
        if self.kind == "device":
            return c.device_frames(self._cap, self.stats, should_stop=self._stop.is_set)
        return c.paced(c.video_frames(self._cap, time.time_ns(), self.stats, fps=self.fps),
                       sleep=lambda s: self._stop.wait(s))

    def _run(self) -> None:
        try:
            for frame in self._frames():
                if self._stop.is_set():
                    break
                self.counters.record_in()
                t0 = time.perf_counter_ns()
                self._pub.put({"header": header(frame.t_ns, "camera"), "format": "jpeg", "data": frame.jpeg})
                self.counters.record_out((time.perf_counter_ns() - t0) / 1e3, None)
        except Exception:
            log.exception("camera source failed")
        finally:
            self.finished.set()

    def summary(self) -> dict:
        return {**self.counters.run_summary(), **self.stats.as_dict()}

    def start(self) -> None:
        self._thread.start()

    def close(self) -> None:
        if self._stop.is_set():
            return
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5)
        self._cap.release()
        self._pub.close()
