"""`softtwin session`: a reference sequence to the pressure station, every modality sampled at 10 Hz, recorded.

The loop runs on a fixed grid of the monotonic clock (tick k at ``t0 + k / rate_hz``; a late tick
is not made up, the grid stays). At each tick, in this order:

1. the sample request goes out (:meth:`StationClient.request_sample`); its host stamp, CLOCK_REALTIME
   taken just before the write, is the stamp of everything recorded for this tick;
2. the answer becomes ``sensors/raw`` (board time, pressure, strain, valve duty, reference);
3. when emulated, the true curvature at the sampled instant (paired by the board's sample counter,
   taken without waiting: normally at once, else a tick later) goes out as ``truth/radius``; the camera
   frame for that stamp is handed to the camera worker process (:mod:`softtwin.station.camera_worker`:
   the virtual camera renders that true state, or a
   real camera's latest frame is taken), which returns the JPEG and its radius
   (``softtwin.curvature.stage.CurvatureCore``), published as ``camera/image`` and ``camera/radius``
   with the sample's stamp a tick or two later;
4. then, when the sequence moved on, the new reference is sent (after the sample, so the exchange
   never delays a stamp; the board reports the reference it uses in the next sample).

Everything is published on the Zenoh keys of the robot (live viewers and stages can join) and
recorded by the in-process recorder (``softtwin.record.recorder.Recorder``: its own writer thread,
so the fsync once a second never stalls the loop). The session ends after ``duration_s``, on
SIGINT/SIGTERM, or when the station has not answered ``max_failures`` requests in a row (a board
that stopped answering); in every case the recording is finalized.

With ``realtime_priority`` this process (and the emulated board) run with SCHED_FIFO: on a loaded
machine the wake-up of a normal thread waits behind every runnable task (see :meth:`_enter_realtime`
and the figures of ``softtwin bench session`` in docs/benchmarks.md).
"""

from __future__ import annotations

import json
import math
import os
import time
from collections import OrderedDict
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from softtwin import keys
from softtwin.bus.publisher import StreamPublisher, close_publishers
from softtwin.errors import ConfigError
from softtwin.ids import validate_robot_id
from softtwin.msgs import header
from softtwin.record.recorder import Recorder, RecorderConfig
from softtwin.record.writer import WriterConfig
from softtwin.station.camera_worker import CameraWorker, WorkerSpec
from softtwin.station.cameras import open_device_camera, parse_camera
from softtwin.station.client import ClientError, StationClient
from softtwin.station.emulated import EmulatorProcess
from softtwin.station.firmware import FirmwareConfig
from softtwin.station.plant import PlantConfig
from softtwin.station.references import ReferenceConfig, ReferenceSequence

STREAMS = ("sensors/raw", "camera/image", "camera/radius", "truth/radius")
STATUS_OK, STATUS_STRAIGHT = 0, 2
STRAIGHT_BELOW_PER_MM = 1e-5   # truth: a radius above 100 m is straight


@dataclass(frozen=True)
class SessionConfig:
    duration_s: float = 60.0
    rate_hz: float = 10.0
    output: Path = Path("recordings/session.mcap")
    port: str | None = None            # None: the emulated station on a pty
    camera: str = "sim"                # sim | device:N | none
    radius: bool = True                # camera/radius from each frame
    camera_model_json: str | None = None  # a real camera's plane model (needed for its radius)
    camera_max_pending: int = 10       # frames waiting in the camera worker before new ones are dropped
    references: ReferenceConfig = field(default_factory=ReferenceConfig)
    timeout_s: float = 0.05
    max_failures: int = 20             # consecutive failed requests that end the session
    seed: int = 0
    emulator_fault_rate: float = 0.0   # fault injection of the emulated board
    emulator_hang_after_s: float | None = None  # the emulated board stops answering after this time
    realtime_priority: int | None = None  # SCHED_FIFO priority of the sampling thread (None: normal scheduling)

    def __post_init__(self) -> None:
        if not 0 < self.duration_s <= 7 * 24 * 3600:
            raise ConfigError(f"--duration must be in (0, 604800] s, got {self.duration_s}")
        if not 0 < self.rate_hz <= 100:
            raise ConfigError(f"the sampling rate must be in (0, 100] Hz, got {self.rate_hz}")
        if not 0 < self.timeout_s < 1.0 / self.rate_hz:
            raise ConfigError(f"the station timeout {self.timeout_s} s must be shorter than a period")
        if self.realtime_priority is not None and not 1 <= self.realtime_priority <= 99:
            raise ConfigError("the real-time priority must be 1..99")
        if self.max_failures < 1:
            raise ConfigError("max_failures must be at least 1")
        if not 0 <= self.emulator_fault_rate <= 1:
            raise ConfigError("the emulator fault rate must be in [0, 1]")
        if self.port is not None and (self.emulator_fault_rate or self.emulator_hang_after_s is not None):
            raise ConfigError("emulator faults need the emulated station (no --port)")
        kind, _ = parse_camera(self.camera)
        if kind == "sim" and self.port is not None:
            raise ConfigError("--camera sim renders the emulated finger; with --port use --camera device:N or none")

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz


def plant_config_for(profile, seed: int = 0) -> PlantConfig:
    """The emulated plant of a station profile: its length and curvature gain from the actuator."""
    a = profile.actuator
    return PlantConfig(length_mm=a.chamber_length_mm,
                       curvature_per_mm_per_bar=a.max_curvature_per_mm / a.max_pressure_bar, seed=seed)


def truth_curvature_message(stamp_ns: int, curvature_per_mm: float) -> dict:
    straight = curvature_per_mm < STRAIGHT_BELOW_PER_MM
    return {"header": header(stamp_ns, "base"), "source": "sim",
            "status": STATUS_STRAIGHT if straight else STATUS_OK,
            "radius_mm": 0.0 if straight else 1.0 / curvature_per_mm,
            "curvature_per_mm": 0.0 if straight else float(curvature_per_mm),
            "residual_mm": 0.0, "point_count": 0, "centre_px": np.zeros(0)}


def sleep_until(deadline_monotonic: float, spin_s: float = 0.0015) -> None:
    """Coarse sleep, then a short spin: sleep alone overshoots by 0.1-1 ms under load."""
    while True:
        remaining = deadline_monotonic - time.monotonic()
        if remaining <= 0:
            return
        if remaining > spin_s:
            time.sleep(remaining - spin_s)


def jitter_stats(stamps_ns: list[int], period_s: float) -> dict:
    """Deviation of the intervals between consecutive request stamps from the period (ms)."""
    if len(stamps_ns) < 2:
        return {"intervals": 0}
    d = np.abs(np.diff(np.asarray(stamps_ns, dtype=np.int64)) / 1e6 - period_s * 1e3)
    return {"intervals": int(d.size), "jitter_p50_ms": float(np.percentile(d, 50)),
            "jitter_p99_ms": float(np.percentile(d, 99)), "jitter_max_ms": float(d.max())}


class StationSession:
    """One recorded session; :meth:`run` blocks until it ends and returns the summary."""

    def __init__(self, session, profile, robot: str, config: SessionConfig, registry,
                 metadata: dict[str, str] | None = None) -> None:
        validate_robot_id(robot)
        self.profile, self.robot, self.config, self.registry = profile, robot, config, registry
        self.emulator = None
        self.camera = None       # a DeviceCamera (real camera)
        self.worker = None       # the CameraWorker (virtual camera and/or radius)
        self.camera_model_json: str | None = None
        self.recorder = None
        self._pubs: dict = {}
        try:
            if config.port is None:
                self.plant_config = plant_config_for(profile, config.seed)
                self.emulator = EmulatorProcess(FirmwareConfig(plant=self.plant_config),
                                                fault_rate=config.emulator_fault_rate, seed=config.seed,
                                                realtime_priority=config.realtime_priority).start()
                port = self.emulator.path
            else:
                port = config.port
            self.source = f"station:{config.port or 'emulated'}"
            self.client = StationClient(port, baud=profile.serial.baud, timeout_s=config.timeout_s)
            if not self.client.open():  # a wrong port is an error now, not 20 failed requests and an empty file
                raise OSError(self.client.open_error or f"cannot open the station at {port}")
            kind, index = parse_camera(config.camera)
            if kind == "device":
                self.camera = open_device_camera(index)
            if kind != "none":
                spec = WorkerSpec(render=kind == "sim", radius=config.radius,
                                  length_mm=profile.actuator.chamber_length_mm, seed=config.seed,
                                  camera_model_json=config.camera_model_json)
                self.worker = CameraWorker(spec, config.camera_max_pending)
                self.camera_model_json = self.worker.camera_model_json
            self._pubs = self._publishers(session)
            self.recorder = Recorder(session, RecorderConfig(writer=WriterConfig(output=config.output),
                                                             keyexprs=(keys.robot_keys(robot),)),
                                     registry, session_metadata=self._metadata(metadata or {}),
                                     attachments=self._attachments())
        except BaseException:
            self.close()
            raise
        self.references = ReferenceSequence(config.references)
        self._awaiting: OrderedDict[int, int] = OrderedDict()   # sample counter -> stamp, truth not yet here
        self.truth_missing = 0

    def _publishers(self, session) -> dict:
        names = ["sensors/raw"]
        if self.worker is not None:
            names.append("camera/image")
            if self.config.radius and self.camera_model_json is not None:
                names.append("camera/radius")
        if self.emulator is not None:
            names.append("truth/radius")
        return {n: StreamPublisher(session, keys.data_key(self.robot, n), keys.stream(n).type_name, self.registry)
                for n in names}

    def _metadata(self, extra: dict[str, str]) -> dict[str, str]:
        c = self.config
        station = {"source": self.source, "rate_hz": c.rate_hz, "timeout_s": c.timeout_s,
                   "stamp": "host CLOCK_REALTIME just before the sample request was written",
                   "references": asdict(c.references), "camera": c.camera, "seed": c.seed}
        if self.emulator is not None:
            station["plant"] = asdict(self.plant_config)
        meta = {**extra, "profile": self.profile.name, "robot": self.robot, "station": json.dumps(station)}
        if self.camera_model_json is not None:
            meta["camera_model"] = self.camera_model_json
        return meta

    def _attachments(self) -> list[tuple[str, str, bytes]]:
        out = []
        src = self.profile.source_path
        if src is not None and Path(src).exists():
            out.append((f"{self.profile.name}.toml", "application/toml", Path(src).read_bytes()))
        if self.camera_model_json is not None:
            # lazy: pulls in cv2
            from softtwin.camera.model import ATTACHMENT_NAME, MEDIA_TYPE

            out.append((ATTACHMENT_NAME, MEDIA_TYPE, self.camera_model_json.encode()))
        return out

    # --- the loop ----------------------------------------------------------------------------------
    def run(self, should_stop: Callable[[], bool] = lambda: False,
            progress: Callable[[dict], None] | None = None) -> dict:
        previous = self._enter_realtime()
        try:
            summary = self._run(should_stop, progress)
        finally:
            if previous is not None:
                self._restore(previous)
        summary["realtime"] = self._realtime_note
        return summary

    def _enter_realtime(self):
        """SCHED_FIFO for every thread of this process; the old policies to restore, or None.

        On a loaded machine a woken thread waits for a CPU behind every runnable task (measured here
        at load 10-12 on 2 cores: p99 22-75 ms). The sampling thread alone is not enough: it needs the
        GIL, and a normal-priority thread preempted while holding it (the recorder's writer, Zenoh's
        receive threads, the pipe readers) makes it wait anyway. So the whole process goes real-time
        (it sleeps most of each period; the camera worker stays normal and drops frames when late)."""
        self._realtime_note = "off"
        prio = self.config.realtime_priority
        if prio is None:
            return None
        previous = {}
        try:
            for tid in (int(t) for t in os.listdir("/proc/self/task")):
                try:
                    previous[tid] = (os.sched_getscheduler(tid), os.sched_getparam(tid))
                    os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(prio))
                except ProcessLookupError:  # a thread that just ended
                    previous.pop(tid, None)
        except (OSError, AttributeError) as exc:
            self._restore(previous)
            self._realtime_note = f"not permitted ({exc}); normal scheduling"
            return None
        self._realtime_note = f"SCHED_FIFO priority {prio}, {len(previous)} threads"
        return previous

    @staticmethod
    def _restore(previous: dict) -> None:
        """The old policies back; threads started meanwhile inherited SCHED_FIFO (Zenoh's runtime
        keeps its workers for the life of the process), so they go back to normal scheduling too."""
        for tid, (policy, param) in previous.items():
            try:
                os.sched_setscheduler(tid, policy, param)
            except OSError:
                pass
        for _ in range(5):  # a thread being started right now inherits FIFO: look again until none is left
            try:
                tids = [int(t) for t in os.listdir("/proc/self/task")]
            except OSError:
                return
            left = 0
            for tid in tids:
                if tid in previous:
                    continue
                try:
                    if os.sched_getscheduler(tid) == os.SCHED_FIFO:
                        os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
                        left += 1
                except OSError:
                    pass
            if not left:
                return
            time.sleep(0.01)

    def _run(self, should_stop, progress) -> dict:
        c = self.config
        n_ticks = int(math.floor(c.duration_s * c.rate_hz + 1e-9))
        attempts: list[int] = []
        status_counts: dict[str, int] = {}
        last = {"reference_bar": math.nan}
        ended = "duration"
        sent_reference: float | None = None
        first = self.references.at(0.0)
        r = self.client.set_reference(first)
        if not isinstance(r, ClientError):
            sent_reference = first
        t0 = time.monotonic() + c.period_s
        hang_at = None if c.emulator_hang_after_s is None else t0 + c.emulator_hang_after_s
        next_progress = t0
        samples = skipped = 0
        k = 0
        while k < n_ticks:
            if should_stop():
                ended = "interrupted"
                break
            tick_at = t0 + k * c.period_s
            sleep_until(tick_at)
            if hang_at is not None and time.monotonic() >= hang_at and self.emulator is not None:
                self.emulator.stop_answering()
                hang_at = None
            result = self.client.request_sample()
            attempts.append(result.stamp_ns)
            if isinstance(result, ClientError):
                if self.client.counters.consecutive_failures >= c.max_failures:
                    ended = "station stopped answering"
                    break
            else:
                samples += 1
                self._publish_tick(result, last)
            if self.emulator is not None:
                self._take_truths()
            self._publish_frames(self.worker.results() if self.worker is not None else [], status_counts, last)
            reference = self.references.at((k + 1) * c.period_s)
            room_s = tick_at + c.period_s - time.monotonic()
            if reference != sent_reference and room_s > c.timeout_s + 0.005:  # else next tick: never overrun
                ack = self.client.set_reference(reference)
                if not isinstance(ack, ClientError):
                    sent_reference = reference
            k += 1
            now = time.monotonic()
            if progress is not None and now >= next_progress:
                next_progress = now + 1.0
                progress({"elapsed_s": k * c.period_s, "duration_s": c.duration_s, "samples": samples,
                          "errors": int(sum(self.client.counters.errors.values())), **last})
            # a tick that overran its period is not made up: skip to the next grid point
            behind = min(int((time.monotonic() - t0) / c.period_s) - k, n_ticks - k)
            if behind > 0:
                k += behind
                skipped += behind
        if self.emulator is not None:
            self._take_truths(wait_s=0.5)
        if self.worker is not None:
            self._publish_frames(self.worker.finish(), status_counts, last)
        summary = self._summary(ended, samples, attempts, status_counts, last)
        summary["ticks"], summary["skipped_ticks"] = n_ticks, skipped
        return summary

    def _publish_tick(self, stamped, last: dict) -> None:
        s, stamp_ns = stamped.sample, stamped.stamp_ns
        values = np.array([s.board_time_s, s.pressure_bar, s.strain_v, s.valve_duty, s.reference_bar])
        sensors = self.profile.sensors
        self._pubs["sensors/raw"].put({"header": header(stamp_ns, "base"), "source": self.source,
                                       "sample_index": s.counter, "channel_names": list(sensors.channels),
                                       "units": list(sensors.units), "values": values})
        last.update(pressure_bar=s.pressure_bar, strain_v=s.strain_v, reference_bar=s.reference_bar)
        if self.emulator is not None:
            self._awaiting[s.counter] = stamp_ns
            self._take_truths()
        elif self.worker is not None and self.camera is not None:
            jpeg = self.camera.frame(stamp_ns)
            if jpeg is not None:
                self.worker.submit(stamp_ns, jpeg=jpeg)

    def _take_truths(self, wait_s: float = 0.0) -> None:
        """Publish the true state of the samples whose truth arrived (in order) and queue their frames.

        The emulator sends it before the answer, but its pipe reader is an ordinary thread: the loop
        never waits for it (``wait_s`` only at the end), a late truth goes out a tick later with its
        own sample's stamp; one that never comes (over 50 samples behind) is counted."""
        newest = next(reversed(self._awaiting), None)
        while self._awaiting:
            counter, stamp_ns = next(iter(self._awaiting.items()))
            truth = self.emulator.truth_for(counter, wait_s) if wait_s else self.emulator.truth_ready(counter)
            if truth is None:
                if newest is not None and newest - counter > 50 or wait_s:
                    del self._awaiting[counter]
                    self.truth_missing += 1
                    continue
                return
            del self._awaiting[counter]
            self._pubs["truth/radius"].put(truth_curvature_message(stamp_ns, truth.curvature_per_mm))
            if self.worker is not None:
                self.worker.submit(stamp_ns, curvature_per_mm=truth.curvature_per_mm)

    def _publish_frames(self, frames, status_counts: dict[str, int], last: dict) -> None:
        for stamp_ns, jpeg, radius in frames:
            self._pubs["camera/image"].put({"header": header(stamp_ns, "camera"), "format": "jpeg", "data": jpeg})
            if radius is None or "camera/radius" not in self._pubs:
                continue
            self._pubs["camera/radius"].put(radius)
            name = {0: "ok", 1: "no_fit", 2: "straight", 3: "degenerate"}.get(radius["status"], "other")
            status_counts[name] = status_counts.get(name, 0) + 1
            last["radius_mm"] = radius["radius_mm"] if radius["status"] == STATUS_OK else None

    def _summary(self, ended: str, samples: int, attempts: list[int], status_counts: dict, last: dict) -> dict:
        c = self.client.counters
        out = {"ended": ended, "source": self.source, "robot": self.robot, "profile": self.profile.name,
               "requests": len(attempts), "samples": samples, "client": c.snapshot(),
               "timing": jitter_stats(attempts, self.config.period_s), "radius": status_counts,
               "duration_s": (attempts[-1] - attempts[0]) / 1e9 if len(attempts) > 1 else 0.0}
        if self.emulator is not None:
            out["emulator"] = {**self.emulator.stats(), "truth_missing": self.truth_missing}
        if self.worker is not None:
            w = self.worker
            out["camera"] = {"frames": w.completed, "dropped": w.dropped, "failed": w.failed,
                             "last_failure": w.last_failure}
            if self.camera is not None:
                out["camera"]["frame_age_p99_ms"] = self.camera.age_p99_ms()
        return out

    def close(self) -> dict:
        """Stop the recorder (the file is finalized), then the publishers, the camera and the station."""
        result: dict = {}
        if self.recorder is not None:
            result = self.recorder.stop()
            result["stats"] = self.recorder.stats()
            self.recorder = None
        close_publishers(self._pubs.values())
        self._pubs = {}
        for part in ("worker", "camera"):
            obj = getattr(self, part, None)
            if obj is not None:
                obj.close()
                setattr(self, part, None)
        client = getattr(self, "client", None)
        if client is not None:
            client.close()
        if self.emulator is not None:
            self.emulator.stop()
            self.emulator = None
        return result
