"""Camera frames from an OpenCV capture (a device or a video file) as JPEG with capture times.

Pure-ish iterators: the `cv2.VideoCapture` is opened by the caller (`open_device`, `open_video`)
and passed in, the clocks too, so the logic runs on any capture-like object.

- JPEG stays JPEG: an MJPG video is read in OpenCV's raw mode (`CAP_PROP_FORMAT = -1`: the
  demuxed packets, each a JPEG) and a device is asked for MJPG without conversion; only other
  sources are decoded and re-encoded.
- Capture times (CLOCK_REALTIME, ns): a device frame is stamped at `grab()`, corrected by the
  driver's buffer timestamp when it gives a plausible one (V4L2 stamps buffers on
  CLOCK_MONOTONIC: realtime = now_realtime - (now_monotonic - driver)); a video frame is
  `start_ns` + its time in the container (`CAP_PROP_POS_MSEC`), or index / fps when asked.
- Corrupt frames are counted and skipped: a packet that is not a whole decodable JPEG, or a
  failed read followed by a good one. Failed reads with no good frame after them end the video;
  fewer frames than the container announced is reported as ending early.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

import cv2
import numpy as np

from softtwin.errors import SofttwinError

MAX_CONSECUTIVE_FAILURES = 30
"""Failed reads in a row after which a video has ended (or a device is gone)."""
DRIVER_STAMP_MAX_AGE_NS = 1_000_000_000
"""A driver timestamp older than this at grab (or in the future) is not trusted."""


TEXT_CODECS = ("ansi", "bin", "xbin", "idf", "tty")
"""FFmpeg 'decoders' that render text files as video: refused as not a video."""


class CaptureError(SofttwinError, ValueError):
    """A one-line, user-facing reason why a camera or video cannot be read."""


@dataclass(frozen=True)
class CapturedFrame:
    index: int
    """Position in the source (0-based; for a video, the frame's index in the file)."""
    t_ns: int
    """Capture time, CLOCK_REALTIME ns."""
    jpeg: bytes
    reencoded: bool


@dataclass
class CaptureStats:
    frames: int = 0
    """Frames yielded."""
    corrupt: int = 0
    reencoded: int = 0
    expected: int | None = None
    """Frames the container announced (video), None if unknown."""
    driver_stamps: int = 0
    """Device frames stamped from the driver's timestamp."""

    @property
    def ended_early(self) -> bool:
        return self.expected is not None and self.frames + self.corrupt < self.expected

    def as_dict(self) -> dict:
        return {"frames": self.frames, "corrupt": self.corrupt, "reencoded": self.reencoded,
                "expected": self.expected, "ended_early": self.ended_early, "driver_stamps": self.driver_stamps}


def quiet_video_logs() -> None:
    """OpenCV and FFmpeg print warnings on stderr for every missing device or damaged packet; the
    CLI reports those itself. Must run before the first capture is opened."""
    os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
    try:
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
    except AttributeError:
        pass


def open_device(index: int, width: int | None = None, height: int | None = None, fps: float | None = None):
    """An opened capture on camera device `index`, asked for MJPG (passed through as JPEG)."""
    if index < 0:
        raise CaptureError(f"camera device index must be >= 0, got {index}")
    cap = cv2.VideoCapture(int(index))
    if not cap.isOpened():
        cap.release()
        node = Path(f"/dev/video{index}")
        why = "does not exist" if not node.exists() else "cannot be opened (busy or no permission?)"
        raise CaptureError(f"no such camera device {index} ({node} {why})")
    cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*"MJPG"))
    if width:
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, int(width))
    if height:
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, int(height))
    if fps:
        cap.set(cv2.CAP_PROP_FPS, float(fps))
    cap.set(cv2.CAP_PROP_CONVERT_RGB, 0)   # MJPG buffers as they come (1 x N bytes) where the backend can
    return cap


def fourcc_of(cap) -> str:
    code = int(cap.get(cv2.CAP_PROP_FOURCC))
    return "".join(chr((code >> (8 * i)) & 0xFF) for i in range(4)) if code > 0 else ""


def open_video(path: str | Path):
    """(capture, raw_jpeg): an opened capture on a video file; MJPG files in raw packet mode."""
    p = Path(path)
    if not p.exists():
        raise CaptureError(f"{p}: no such file")
    if not p.is_file():
        raise CaptureError(f"{p}: not a file")
    cap = cv2.VideoCapture(str(p), cv2.CAP_FFMPEG)
    if not cap.isOpened():
        cap.release()
        raise CaptureError(f"{p}: not a video (no decoder could open it)")
    codec = fourcc_of(cap)
    if codec.strip().lower() in TEXT_CODECS:
        cap.release()
        raise CaptureError(f"{p}: not a video (a text file: FFmpeg would render it as '{codec}' text art)")
    raw = codec.upper() in ("MJPG", "JPEG", "MJPA")
    if raw and not cap.set(cv2.CAP_PROP_FORMAT, -1):
        raw = False
    # FFmpeg opens almost anything; a file whose first frames do not read is not a video
    ok = False
    for _ in range(3):
        ok, _frame = cap.read()
        if ok:
            break
    cap.release()
    if not ok:
        raise CaptureError(f"{p}: not a video (no frame could be read)")
    cap = cv2.VideoCapture(str(p), cv2.CAP_FFMPEG)
    if raw:
        cap.set(cv2.CAP_PROP_FORMAT, -1)
    return cap, raw


def is_jpeg_buffer(frame) -> bool:
    a = np.asarray(frame)
    return a.dtype == np.uint8 and (a.ndim == 1 or (a.ndim == 2 and a.shape[0] == 1)) and a.size > 4 \
        and a.ravel()[0] == 0xFF and a.ravel()[1] == 0xD8


def to_jpeg(frame, quality: int = 90) -> tuple[bytes, bool] | None:
    """(JPEG bytes, re-encoded?) of a raw JPEG buffer or a decoded image; None if corrupt."""
    a = np.asarray(frame)
    if is_jpeg_buffer(a):
        data = a.ravel()
        # a whole JPEG ends with EOI and decodes (a reduced decode is enough to tell)
        if data[-2] != 0xFF or data[-1] != 0xD9 or cv2.imdecode(data, cv2.IMREAD_REDUCED_GRAYSCALE_8) is None:
            return None
        return data.tobytes(), False
    if a.dtype != np.uint8 or a.ndim not in (2, 3) or min(a.shape[:2]) < 2:
        return None
    ok, buf = cv2.imencode(".jpg", a, [int(cv2.IMWRITE_JPEG_QUALITY), int(quality)])
    return (buf.tobytes(), True) if ok else None


def driver_corrected_ns(grab_realtime_ns: int, grab_monotonic_ns: int, driver_ms: float) -> int | None:
    """Realtime capture time from a driver's CLOCK_MONOTONIC buffer stamp (ms), or None if the
    stamp is missing or implausible (zero, in the future, older than a second)."""
    if not driver_ms or driver_ms <= 0 or driver_ms != driver_ms:
        return None
    age_ns = grab_monotonic_ns - int(driver_ms * 1e6)
    if not 0 <= age_ns <= DRIVER_STAMP_MAX_AGE_NS:
        return None
    return grab_realtime_ns - age_ns


def video_frames(cap, start_ns: int, stats: CaptureStats | None = None, fps: float | None = None,
                 quality: int = 90) -> Iterator[CapturedFrame]:
    """The frames of an opened video. Times: `start_ns` + container time (or index / `fps`)."""
    stats = stats if stats is not None else CaptureStats()
    count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
    stats.expected = count if count > 0 else None
    container_fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
    index = -1
    pending_failures = 0
    while pending_failures < MAX_CONSECUTIVE_FAILURES:
        ok, frame = cap.read()
        index += 1
        if not ok or frame is None:
            pending_failures += 1
            continue
        stats.corrupt += pending_failures   # failed reads followed by a good one were damaged frames
        pending_failures = 0
        pos_ms = float(cap.get(cv2.CAP_PROP_POS_MSEC) or 0.0)
        if fps:
            offset_ns = int(round(index * 1e9 / fps))
        elif pos_ms > 0 or index == 0:
            offset_ns = int(round(pos_ms * 1e6))
        elif container_fps > 0:
            offset_ns = int(round(index * 1e9 / container_fps))
        else:
            offset_ns = 0
        jpeg = to_jpeg(frame, quality)
        if jpeg is None:
            stats.corrupt += 1
            continue
        stats.frames += 1
        stats.reencoded += jpeg[1]
        yield CapturedFrame(index, int(start_ns) + offset_ns, jpeg[0], jpeg[1])


def device_frames(cap, stats: CaptureStats | None = None, quality: int = 90,
                  realtime_ns: Callable[[], int] = time.time_ns,
                  monotonic_ns: Callable[[], int] = time.monotonic_ns,
                  should_stop: Callable[[], bool] = lambda: False) -> Iterator[CapturedFrame]:
    """Frames of an opened device until `should_stop()` or the device stops giving frames."""
    stats = stats if stats is not None else CaptureStats()
    failures = 0
    index = 0
    while not should_stop() and failures < MAX_CONSECUTIVE_FAILURES:
        if not cap.grab():
            failures += 1
            stats.corrupt += 1
            time.sleep(0.01)
            continue
        t_real, t_mono = realtime_ns(), monotonic_ns()
        ok, frame = cap.retrieve()
        jpeg = to_jpeg(frame, quality) if ok and frame is not None else None
        if jpeg is None:
            failures += 1
            stats.corrupt += 1
            continue
        failures = 0
        corrected = driver_corrected_ns(t_real, t_mono, float(cap.get(cv2.CAP_PROP_POS_MSEC) or 0.0))
        if corrected is not None:
            stats.driver_stamps += 1
        stats.frames += 1
        stats.reencoded += jpeg[1]
        yield CapturedFrame(index, corrected if corrected is not None else t_real, jpeg[0], jpeg[1])
        index += 1


def paced(frames: Iterator[CapturedFrame], sleep: Callable[[float], None] = time.sleep,
          clock_ns: Callable[[], int] = time.monotonic_ns) -> Iterator[CapturedFrame]:
    """Video frames at their own pace: frame k leaves when its time since the first has elapsed."""
    first_t = first_clock = None
    for f in frames:
        if first_t is None:
            first_t, first_clock = f.t_ns, clock_ns()
        delay_ns = (f.t_ns - first_t) - (clock_ns() - first_clock)
        if delay_ns > 0:
            sleep(delay_ns / 1e9)
        yield f
