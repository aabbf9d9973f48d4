"""Frame iterators over real OpenCV captures of video files written here; clear errors for bad sources."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from camvideo_helpers import corrupt_frames, jpeg_offsets, write_virtual_video

from softtwin.bus.ports import free_port
from softtwin.camera import capture
from softtwin.camera.capture import CaptureError, CaptureStats
from softtwin.cli.main import main
from st_helpers import run_softtwin

START_NS = 1_700_000_000_000_000_000


@pytest.fixture(autouse=True)
def _quiet():
    capture.quiet_video_logs()


def test_mjpg_video_is_passed_through_with_container_times(tmp_path):
    path = tmp_path / "v.avi"
    write_virtual_video(path, n=12)
    cap, raw = capture.open_video(path)
    assert raw
    stats = CaptureStats()
    frames = list(capture.video_frames(cap, START_NS, stats))
    assert [f.index for f in frames] == list(range(12))
    assert [f.t_ns - START_NS for f in frames] == [round(k * 1e9 / 30) for k in range(12)]
    assert not any(f.reencoded for f in frames) and stats.reencoded == 0
    # the JPEG bytes are the file's own packets
    data = path.read_bytes()
    for f in frames:
        assert f.jpeg[:3] == b"\xff\xd8\xff" and f.jpeg in data
    assert stats.as_dict() == {"frames": 12, "corrupt": 0, "reencoded": 0, "expected": 12, "ended_early": False,
                               "driver_stamps": 0}
    # --fps: index / fps instead of the container's times
    cap, _ = capture.open_video(path)
    assert [f.t_ns - START_NS for f in capture.video_frames(cap, START_NS, fps=10.0)][:3] == [0, 100_000_000,
                                                                                              200_000_000]


def test_mp4v_video_is_reencoded(tmp_path):
    path = tmp_path / "v.mp4"
    write_virtual_video(path, n=8, fourcc="mp4v")
    cap, raw = capture.open_video(path)
    assert not raw
    stats = CaptureStats()
    frames = list(capture.video_frames(cap, START_NS, stats, quality=80))
    assert len(frames) == 8 and all(f.reencoded for f in frames) and stats.reencoded == 8
    img = cv2.imdecode(np.frombuffer(frames[3].jpeg, np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (480, 640, 3)


def test_corrupt_and_truncated_videos(tmp_path):
    good = tmp_path / "v.avi"
    write_virtual_video(good, n=20)
    bad = tmp_path / "corrupt.avi"
    corrupt_frames(good, bad, [4, 5, 11])
    cap, _ = capture.open_video(bad)
    stats = CaptureStats()
    frames = list(capture.video_frames(cap, START_NS, stats))
    assert stats.corrupt == 3 and stats.frames == 17 and not stats.ended_early
    assert [f.index for f in frames] == [k for k in range(20) if k not in (4, 5, 11)]
    assert frames[4].t_ns - START_NS == round(6 * 1e9 / 30)     # frames keep their own times
    data = good.read_bytes()
    cut = tmp_path / "cut.avi"
    cut.write_bytes(data[:jpeg_offsets(data)[9] + 500])            # ends inside frame 9
    cap, _ = capture.open_video(cut)
    stats = CaptureStats()
    frames = list(capture.video_frames(cap, START_NS, stats))
    assert stats.ended_early and stats.expected == 20 and stats.frames == len(frames) == 9


def test_bad_video_files(tmp_path):
    with pytest.raises(CaptureError, match="no such file"):
        capture.open_video(tmp_path / "missing.avi")
    with pytest.raises(CaptureError, match="not a file"):
        capture.open_video(tmp_path)
    (tmp_path / "noise.avi").write_bytes(np.random.default_rng(0).bytes(5000))
    with pytest.raises(CaptureError, match="not a video"):
        capture.open_video(tmp_path / "noise.avi")
    (tmp_path / "notes.txt").write_text("not a video at all\n" * 50)
    with pytest.raises(CaptureError, match="not a video"):
        capture.open_video(tmp_path / "notes.txt")
    (tmp_path / "empty.mp4").write_bytes(b"")
    with pytest.raises(CaptureError, match="not a video"):
        capture.open_video(tmp_path / "empty.mp4")


def test_missing_device():
    with pytest.raises(CaptureError, match="no such camera device 99"):
        capture.open_device(99)
    with pytest.raises(CaptureError, match=">= 0"):
        capture.open_device(-1)


def test_frame_to_jpeg_and_driver_stamps():
    img = np.random.default_rng(1).integers(0, 255, (48, 64, 3), dtype=np.uint8)
    jpeg, reencoded = capture.to_jpeg(img)
    assert reencoded and jpeg[:2] == b"\xff\xd8"
    buf = np.frombuffer(jpeg, np.uint8).reshape(1, -1)
    assert capture.to_jpeg(buf) == (jpeg, False)
    assert capture.to_jpeg(buf[:, : buf.size // 2]) is None           # truncated JPEG
    assert capture.to_jpeg(np.zeros((1, 0), np.uint8)) is None
    assert capture.to_jpeg(np.zeros((5,), np.float32)) is None
    # a driver stamp 20 ms before the grab moves the capture time back by 20 ms
    assert capture.driver_corrected_ns(10_000_000_000, 5_000_000_000, 4980.0) == 9_980_000_000
    for bad in (0.0, -1.0, float("nan"), 5020.0, 3000.0):
        assert capture.driver_corrected_ns(10_000_000_000, 5_000_000_000, bad) is None


class _FakeDevice:
    """A capture-like object: `capture.device_frames` takes any object with grab/retrieve/get."""

    def __init__(self, frames, stamps_ms):
        self.frames, self.stamps_ms, self.i = frames, stamps_ms, -1

    def grab(self):
        self.i += 1
        return self.i < len(self.frames) and self.frames[self.i] is not False

    def retrieve(self):
        f = self.frames[self.i]
        return (f is not None), f

    def get(self, prop):
        return self.stamps_ms[self.i] if prop == cv2.CAP_PROP_POS_MSEC else 0.0


def test_device_frames_stamps_and_corrupt_frames():
    jpeg, _ = capture.to_jpeg(np.full((32, 32, 3), 90, np.uint8))
    good = np.frombuffer(jpeg, np.uint8).reshape(1, -1)
    dev = _FakeDevice([good, None, good[:, :50], good, np.full((32, 32, 3), 5, np.uint8)],
                      [995.0, 0, 0, 0.0, 1500.0])
    clock = iter(range(1000))
    stats = CaptureStats()
    frames = list(capture.device_frames(dev, stats, realtime_ns=lambda: 50_000_000_000 + next(clock),
                                        monotonic_ns=lambda: 1_000_000_000))
    assert len(frames) == 3 and stats.corrupt == 2 + capture.MAX_CONSECUTIVE_FAILURES
    assert frames[0].t_ns == 50_000_000_000 - 5_000_000        # driver stamp 5 ms before the grab
    assert frames[1].t_ns == 50_000_000_000 + 3                   # no driver stamp: time at grab
    assert frames[2].reencoded and stats.driver_stamps == 1


def test_paced_follows_frame_times():
    frames = [capture.CapturedFrame(k, START_NS + k * 50_000_000, b"", False) for k in range(4)]
    now = [0]
    slept = []

    def sleep(s):
        slept.append(round(s, 6))
        now[0] += int(s * 1e9)

    assert list(capture.paced(iter(frames), sleep=sleep, clock_ns=lambda: now[0])) == frames
    assert slept == [0.05, 0.05, 0.05]


def _flags():
    return ["--no-multicast", "--listen", f"tcp/127.0.0.1:{free_port()}"]


def test_stream_cli_errors_and_early_end(tmp_path, capsys):
    r = run_softtwin("camera", "stream", "--device", "99", *_flags())
    assert r.returncode == 2 and "no such camera device 99" in r.stderr and "Traceback" not in r.stderr
    assert "WARN" not in r.stderr
    r = run_softtwin("camera", "stream", "--video", str(tmp_path / "missing.mp4"), *_flags())
    assert r.returncode == 2 and "no such file" in r.stderr and "Traceback" not in r.stderr
    (tmp_path / "x.avi").write_bytes(b"RIFF" + bytes(300))
    r = run_softtwin("camera", "stream", "--video", str(tmp_path / "x.avi"), *_flags())
    assert r.returncode == 2 and "not a video" in r.stderr and "Traceback" not in r.stderr
    for args, message in [(["--video", "x.avi", "--start-ns", "-5"], "--start-ns must be"),
                          (["--device", "0", "--width", "0"], "--width must be"),
                          (["--video", "x.avi", "--quality", "0"], "--quality must be 1..100"),
                          (["--video", "x.avi", "--max-frames", "0"], "--max-frames must be")]:
        assert main(["camera", "stream", *args, *_flags()]) == 2
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err, (args, err)
    good = tmp_path / "v.avi"
    write_virtual_video(good, n=15)
    data = good.read_bytes()
    cut = tmp_path / "cut.avi"
    cut.write_bytes(data[:jpeg_offsets(data)[8] + 300])
    corrupt_frames(cut, cut, [2])
    r = run_softtwin("camera", "stream", "--video", str(cut), "--start-ns", str(START_NS), *_flags())
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    assert summary["published"] == 7 and summary["corrupt"] >= 1 and summary["ended_early"]
    assert summary["first_stamp_ns"] == START_NS
    assert "ended early" in r.stderr and "published 7 frames" in r.stderr
