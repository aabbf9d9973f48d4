"""A real camera for a session (``--camera device:N``): the latest frame when a sample is taken.

A capture thread keeps the newest frame (latest wins; grabbing is C code that releases the GIL).
At a sample the loop takes that frame and stamps it with the sample's host stamp; how old the
frame really was (at most a frame period plus the driver's delay) is kept in ``ages_ms``. The
virtual camera is rendered in the camera worker (:mod:`softtwin.station.camera_worker`).
"""

from __future__ import annotations

import threading

import numpy as np

from softtwin.errors import ConfigError


class DeviceCamera:
    def __init__(self, index: int, quality: int = 85) -> None:
        # lazy: pulls in cv2
        from softtwin.camera.capture import CaptureStats, device_frames, open_device

        self._cap = open_device(index)   # raises CaptureError with a clear message
        self.stats = CaptureStats()
        self.ages_ms: list[float] = []
        self._latest = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._iter = device_frames(self._cap, self.stats, quality, should_stop=self._stop.is_set)
        self._thread = threading.Thread(target=self._grab, name="session-camera", daemon=True)
        self._thread.start()

    def _grab(self) -> None:
        for f in self._iter:
            with self._lock:
                self._latest = f

    def frame(self, stamp_ns: int) -> bytes | None:
        with self._lock:
            f = self._latest
        if f is None:
            return None
        self.ages_ms.append((stamp_ns - f.t_ns) / 1e6)
        return f.jpeg

    def age_p99_ms(self) -> float:
        return float(np.percentile(self.ages_ms, 99)) if self.ages_ms else 0.0

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self._cap.release()


def parse_camera(spec: str) -> tuple[str, int | None]:
    """``sim`` | ``device:N`` | ``none`` -> (kind, device index); a ConfigError with a clear message otherwise."""
    if spec in ("sim", "none"):
        return spec, None
    if spec.startswith("device:"):
        try:
            index = int(spec.split(":", 1)[1])
        except ValueError:
            raise ConfigError(f"--camera device:N needs a device number, got {spec!r}") from None
        if index < 0:
            raise ConfigError(f"--camera device:N needs a device number >= 0, got {spec!r}")
        return "device", index
    raise ConfigError(f"--camera must be sim, device:N or none, got {spec!r}")


def open_device_camera(index: int) -> DeviceCamera:
    return DeviceCamera(index)   # CaptureError (a SofttwinError and ValueError) when it cannot open
