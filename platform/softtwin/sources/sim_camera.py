"""The virtual camera's frames off the source's tick: render, JPEG, publish on a thread of its own.

Rendering, lens blur and JPEG take milliseconds a frame; on the tick they held up the next ticks of
every robot the process serves (one pacer thread). Here the tick only hands the sample over: cv2
releases the interpreter lock in the heavy parts, at most `max_pending` frames wait and more are
dropped and counted (the frame clock, not the sensor grid, loses), and a frame keeps its sample's stamp.
"""

from __future__ import annotations

import logging
import queue
import threading

from softtwin.msgs import header

log = logging.getLogger(__name__)


class SimCameraThread:
    """`submit(sample)`: render the sample's frame, encode it and `put` it as `camera/image`."""

    def __init__(self, renderer, encode_jpeg, put, jpeg_quality: int = 90, max_pending: int = 2) -> None:
        self._renderer = renderer
        self._encode = encode_jpeg
        self._put = put
        self._quality = jpeg_quality
        self.submitted = self.published = self.dropped = self.failed = 0
        self._q: queue.Queue = queue.Queue(maxsize=max_pending)
        self._thread = threading.Thread(target=self._run, name="sim-camera", daemon=True)
        self._thread.start()

    def submit(self, sample) -> None:
        try:
            self._q.put_nowait(sample)
            self.submitted += 1
        except queue.Full:
            self.dropped += 1

    def _run(self) -> None:
        while True:
            sample = self._q.get()
            if sample is None:
                return
            try:
                frame = self._renderer.render_sample(sample)
                self._put({"header": header(sample.t_ns, "camera"), "format": "jpeg",
                           "data": self._encode(frame.image, self._quality)})
                self.published += 1
            except Exception:  # noqa: BLE001 - one bad frame must not end the camera
                self.failed += 1
                log.exception("virtual camera frame failed")

    def close(self, timeout_s: float = 10.0) -> None:
        """Publish what is queued, then stop (idempotent); the publisher must outlive this call."""
        if self._thread.is_alive():
            self._q.put(None)
            self._thread.join(timeout_s)

    def counts(self) -> dict[str, int]:
        return {"submitted": self.submitted, "published": self.published, "dropped": self.dropped,
                "failed": self.failed}
