"""The pressure station as the live source of a single-chamber robot (`softtwin run --profile flex-finger`).

At each tick of a fixed grid (the profile's 10 Hz unless `--rate`), as `softtwin session` does
(``softtwin.station.session``; this source records nothing itself, `softtwin record` does):

1. a sample is requested from the station (``StationClient``); the host stamp, CLOCK_REALTIME
   just before the request is written, stamps everything of this tick;
2. the answer goes out as `sensors/raw` (board time, pressure, strain, valve duty, reference);
3. with the emulated station, its true curvature at that sample as `truth/radius`, and, unless the
   camera is off, the virtual camera's frame of that true state as `camera/image` (the pipeline's
   `curvature` stage turns it into `camera/radius`);
4. the next reference pressure of a pseudo-random sequence is sent when it changes, so the finger
   moves.

A request that fails (timeout, garbage, a board that stopped answering) is counted and the loop
goes on at the next tick; the client reconnects by itself.

In one process the robot's fused chain is handed each `sensors/raw` frame (`fuse`), on this
thread, with its put, which the chain runs once the armature is out.
"""

from __future__ import annotations

import logging
import time
from typing import Callable

import numpy as np

from softtwin import keys
from softtwin.bus.diagnostics import StageCounters
from softtwin.bus.publisher import StreamPublisher
from softtwin.msgs import header
from softtwin.sources.pacer import PacedLoop, Pacer
from softtwin.station.client import ClientError, StationClient
from softtwin.station.emulated import EmulatorProcess
from softtwin.station.firmware import FirmwareConfig
from softtwin.station.references import ReferenceConfig, ReferenceSequence
from softtwin.station.session import plant_config_for, truth_curvature_message

log = logging.getLogger(__name__)


def station_frame(profile, stamp_ns: int, sample, source: str) -> dict:
    """The `sensors/raw` SensorFrame of one station sample, channels as the profile names them."""
    values = np.array([sample.board_time_s, sample.pressure_bar, sample.strain_v, sample.valve_duty,
                       sample.reference_bar], dtype=np.float64)
    sensors = profile.sensors
    return {"header": header(stamp_ns, "base"), "source": source, "sample_index": int(sample.counter),
            "channel_names": list(sensors.channels), "units": list(sensors.units), "values": values}


class StationSource:
    """The emulated station (``port=None``, in its own process on a pseudo-terminal) or a real one."""

    def __init__(self, session, profile, robot: str, registry, port: str | None = None,
                 rate_hz: float | None = None, camera: bool = True, seed: int = 0) -> None:

        self.profile = profile
        self.rate_hz = float(rate_hz or profile.sensor_rate_hz)
        self.counters = StageCounters("source", robot)
        self.errors = 0
        self.emulator = None
        self.camera = None
        self.references = ReferenceSequence(ReferenceConfig(high_bar=profile.actuator.max_pressure_bar, seed=seed))
        self._sent_reference: float | None = None
        self._downstream: Callable[[dict, Callable[[], object]], None] | None = None
        self._pubs: dict[str, StreamPublisher] = {}
        try:
            if port is None:

                self.emulator = EmulatorProcess(FirmwareConfig(plant=plant_config_for(profile, seed)),
                                                seed=seed).start()
                port = self.emulator.path
                if camera:
                    # lazy: pulls in cv2
                    from softtwin.curvature.render import FlexCamera

                    # the flex finger's virtual camera, the radius stage's default
                    self.camera = FlexCamera(seed=seed)
            self.source = f"station:{'emulated' if self.emulator is not None else port}"
            self.client = StationClient(port, baud=profile.serial.baud,
                                        timeout_s=min(profile.serial.timeout_s, 0.5 / self.rate_hz))
            if not self.client.open():      # a wrong port fails here, before anything runs
                raise OSError(self.client.open_error or f"cannot open the station at {port}")
            names = ["sensors/raw"] + (["truth/radius"] if self.emulator is not None else []) + \
                (["camera/image"] if self.camera is not None else [])
            self._pubs = {n: StreamPublisher(session, keys.data_key(robot, n), keys.stream(n).type_name, registry)
                          for n in names}
        except BaseException:
            self.close()
            raise
        self._loop = PacedLoop(self.rate_hz, self._tick, "station-source")
        self._started = False

    @property
    def camera_model(self):
        """The virtual camera's model (what the `curvature` stage maps pixels with), None without one."""
        return None if self.camera is None else self.camera.camera_model

    def _tick(self, i: int) -> None:
        # lazy: pulls in cv2
        from softtwin.sim.camera import encode_jpeg

        result = self.client.request_sample()
        if isinstance(result, ClientError):
            self.errors += 1
        else:
            self.counters.record_in()
            t0 = time.perf_counter_ns()
            stamp_ns, sample = result.stamp_ns, result.sample
            frame = station_frame(self.profile, stamp_ns, sample, self.source)
            chain_ns = 0
            if self._downstream is None:
                self._pubs["sensors/raw"].put(frame)
            else:   # the fused chain puts the frame once the armature is out
                t1 = time.perf_counter_ns()
                self._downstream(frame, lambda: self._pubs["sensors/raw"].put(frame))
                chain_ns = time.perf_counter_ns() - t1
            truth = self.emulator.truth_for(sample.counter) if self.emulator is not None else None
            if truth is not None:
                self._pubs["truth/radius"].put(truth_curvature_message(stamp_ns, truth.curvature_per_mm))
                if self.camera is not None:
                    frame = self.camera.render(truth.curvature_per_mm, self.profile.actuator.chamber_length_mm)
                    self._pubs["camera/image"].put({"header": header(stamp_ns, "camera"), "format": "jpeg",
                                                    "data": encode_jpeg(frame, 85)})
            self.counters.record_out((time.perf_counter_ns() - t0 - chain_ns) / 1e3, None)
        reference = self.references.at((i + 1) / self.rate_hz)
        if reference != self._sent_reference and not isinstance(self.client.set_reference(reference), ClientError):
            self._sent_reference = reference

    def fuse(self, downstream: Callable[[dict, Callable[[], object]], None]) -> None:
        """Hand each `sensors/raw` frame to `downstream(frame, publish)` (the fused chain) on this thread;
        it calls `publish` (the frame's put) once the armature is out."""
        self._downstream = downstream

    def summary(self) -> dict:
        return {**self.counters.run_summary(), "request_errors": self.errors,
                "client": self.client.counters.snapshot()}

    def stagger(self, phase: float) -> None:
        """Tick `phase` (0-1) of a period after the start (robots of one process staggered)."""
        self._loop.phase = phase % 1.0

    def start(self, pacer: Pacer | None = None) -> None:
        """Tick on `pacer` (shared by the robots of a process), else on a thread of its own."""
        self._loop.start(pacer)
        self._started = True

    def close(self) -> None:
        if getattr(self, "_started", False):
            self._loop.stop()
            self._started = False
        for pub in self._pubs.values():
            pub.close()
        self._pubs = {}
        client = getattr(self, "client", None)
        if client is not None:
            client.close()
        self.camera = None
        if self.emulator is not None:
            self.emulator.stop()
            self.emulator = None
