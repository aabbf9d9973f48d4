"""Frames and their radius in a worker process, so the 10 Hz sampling loop never waits for them.

Rendering a 1280x720 frame, its JPEG and the radius fit take 20-40 ms on an idle core here and
over 100 ms on a loaded one: in the loop's thread they would delay the next sample request, and in
another thread of the same process they hold the GIL when the request is due. So a ``spawn`` child
(:class:`CameraWorker`) owns the virtual camera (``FlexCamera``) and the ``CurvatureCore``: the loop
submits ``(stamp, true curvature)`` for the virtual camera or ``(stamp, JPEG)`` for a real one, and
collects ``(stamp, JPEG, Curvature message)`` in submission order, every result carrying the stamp
of the sample it belongs to. At most ``max_pending`` jobs wait; a job beyond that is dropped and
counted (``dropped``), so a slow machine loses frames, never the sampling rate. A reader thread
takes the results off the pipe (a result arrives in pieces; the loop must never block on one).
"""

from __future__ import annotations

import multiprocessing as mp
import threading
from dataclasses import dataclass

from softtwin.msgs import header

_READY_TIMEOUT_S = 60.0


@dataclass(frozen=True)
class WorkerSpec:
    render: bool                  # True: render the virtual finger; False: JPEGs come from a real camera
    radius: bool = True
    length_mm: float = 100.0
    seed: int = 0
    quality: int = 85
    camera_model_json: str | None = None  # the real camera's plane model (radius of device frames)


def _child_main(conn, spec: WorkerSpec) -> None:
    # lazy: pulls in cv2
    from softtwin.sim.camera import encode_jpeg

    camera = model = core = None
    try:
        if spec.render:
            # lazy: pulls in cv2
            from softtwin.curvature.render import FlexCamera

            camera = FlexCamera(seed=spec.seed)
            model = camera.camera_model
        elif spec.camera_model_json is not None:
            # lazy: pulls in cv2
            from softtwin.camera.model import CameraModel

            model = CameraModel.from_json(spec.camera_model_json)
        if spec.radius and model is not None:
            # lazy: pulls in cv2, scipy, skimage
            from softtwin.curvature.stage import CurvatureCore

            core = CurvatureCore(camera_model=model)
        if camera is not None:  # warm up: the first render and fit load code and caches
            jpeg = encode_jpeg(camera.render(0.01, spec.length_mm), spec.quality)
            if core is not None:
                core.step({"header": header(0, "camera"), "format": "jpeg", "data": jpeg})
                core.counters.__init__()
    except Exception as exc:  # noqa: BLE001 - reported to the parent as a clear error
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    conn.send(("ready", model.to_json() if model is not None else None))
    while True:
        try:
            job = conn.recv()
        except (EOFError, OSError):
            return
        if job[0] == "stop":
            conn.send(("stopped", core.counters.__dict__ if core is not None else {}))
            return
        _, stamp_ns, curvature, jpeg = job
        try:
            if jpeg is None:
                jpeg = encode_jpeg(camera.render(curvature, spec.length_mm), spec.quality)
            image = {"header": header(stamp_ns, "camera"), "format": "jpeg", "data": jpeg}
            radius = core.step(image) if core is not None else None
            conn.send(("done", stamp_ns, jpeg, radius))
        except Exception as exc:  # noqa: BLE001 - one bad frame must not end the camera
            conn.send(("failed", stamp_ns, f"{type(exc).__name__}: {exc}"))


class CameraWorker:
    """The camera/radius child process; see the module docstring."""

    def __init__(self, spec: WorkerSpec, max_pending: int = 10) -> None:
        if max_pending < 1:
            raise ValueError("max_pending must be at least 1")
        self.spec, self.max_pending = spec, max_pending
        self.submitted = self.completed = self.dropped = self.failed = 0
        self.last_failure = ""
        self.camera_model_json: str | None = None
        self.core_counters: dict = {}
        self._done: list[tuple[int, bytes, dict | None]] = []
        self._cond = threading.Condition()
        self._reader: threading.Thread | None = None
        self._reader_done = self._stopped = False
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_child_main, args=(child, spec), name="session-camera", daemon=True)
        self._proc.start()
        child.close()
        if not self._conn.poll(_READY_TIMEOUT_S):
            self.close()
            raise OSError("the camera worker did not start")
        try:
            msg = self._conn.recv()
        except (EOFError, OSError):
            msg = ("error", "it exited at start-up "
                            "(a script starting it needs an `if __name__ == \"__main__\":` guard)")
        if msg[0] != "ready":
            self.close()
            raise OSError(f"the camera worker did not start: {msg[1]}")
        self.camera_model_json = msg[1]
        self._reader = threading.Thread(target=self._read, name="session-camera-pipe", daemon=True)
        self._reader.start()

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None

    @property
    def pending(self) -> int:
        return self.submitted - self.completed - self.failed

    def _read(self) -> None:
        """The reader thread: a 100 KB result arrives in pieces; blocking on it must never be the loop's job."""
        while True:
            try:
                msg = self._conn.recv()
            except (EOFError, OSError, ValueError):
                break
            with self._cond:
                if msg[0] == "done":
                    self.completed += 1
                    self._done.append((msg[1], msg[2], msg[3]))
                elif msg[0] == "failed":
                    self.failed += 1
                    self.last_failure = msg[2]
                elif msg[0] == "stopped":
                    self.core_counters = msg[1]
                    self._stopped = True
                self._cond.notify_all()
                if self._stopped:
                    break
        with self._cond:
            self._reader_done = True
            self._cond.notify_all()

    def submit(self, stamp_ns: int, curvature_per_mm: float | None = None, jpeg: bytes | None = None) -> bool:
        """Queue one frame (a curvature to render, or a JPEG); False when dropped (too many pending)."""
        with self._cond:
            if self.pending >= self.max_pending or self._reader_done:
                self.dropped += 1
                return False
            self.submitted += 1
        self._conn.send(("job", int(stamp_ns), curvature_per_mm, jpeg))
        return True

    def results(self) -> list[tuple[int, bytes, dict | None]]:
        """Finished frames in submission order (never waits)."""
        with self._cond:
            out, self._done = self._done, []
        return out

    def finish(self, timeout_s: float = 10.0) -> list[tuple[int, bytes, dict | None]]:
        """Every pending frame, waiting up to timeout_s for the last."""
        with self._cond:
            self._cond.wait_for(lambda: self.pending <= 0 or self._reader_done, timeout_s)
        return self.results()

    def close(self) -> None:
        proc, self._proc = getattr(self, "_proc", None), None
        if proc is None:
            return
        try:
            self._conn.send(("stop",))
        except (OSError, ValueError):
            pass
        if self._reader is not None:
            self._reader.join(timeout=3)
        proc.join(timeout=5)
        if proc.is_alive():
            proc.terminate()
            proc.join(timeout=2)
        self._conn.close()
