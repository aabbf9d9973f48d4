"""A video file -> `softtwin camera stream` -> Zenoh -> `softtwin stage footage` -> footage/markers_mm, recorded
by `softtwin record --attach` with the camera model; real processes."""

from __future__ import annotations

import json
import signal
import subprocess
import threading
import time

import numpy as np
import pytest
from camvideo_helpers import write_virtual_video
from mcap.reader import make_reader

from softtwin import keys
from softtwin.bus.ports import free_port
from softtwin.bus.session import BusConfig, open_session
from softtwin.camera.model import CameraModel, model_from_recording
from softtwin.msgs import SchemaRegistry, stamp_to_ns
from st_helpers import softtwin_cmd

pytestmark = pytest.mark.e2e
ROBOT = "camtest"
START_NS = 1_750_000_000_123_456_789
N = 40


def _lines(stream, sink: list[str], cv: threading.Condition) -> None:
    for line in stream:
        with cv:
            sink.append(line.rstrip("\n"))
            cv.notify_all()


def test_video_through_the_footage_stage_in_mm(tmp_path):
    video = tmp_path / "virtual.avi"
    truth = write_virtual_video(video, n=N, fps=30.0)
    cam = tmp_path / "rig-camera.json"
    CameraModel.for_sim().save(cam)
    stage_ep = f"tcp/127.0.0.1:{free_port()}"
    stage = subprocess.Popen(softtwin_cmd("stage", "footage", "--camera-model", str(cam), "--robot", ROBOT,
                                          "--no-multicast", "--listen", stage_ep),
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    rec_path = tmp_path / "cam.mcap"
    rec_ep = f"tcp/127.0.0.1:{free_port()}"   # peers do not route for each other: the streamer connects to both
    recorder = subprocess.Popen(softtwin_cmd("record", keys.robot_keys(ROBOT), "-o", str(rec_path),
                                             "--attach", str(cam),
                                             "--no-multicast", "--listen", rec_ep, "--connect", stage_ep),
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    err: list[str] = []
    out: list[str] = []
    rec_err: list[str] = []
    rec_out: list[str] = []
    cv = threading.Condition()
    threads = [threading.Thread(target=_lines, args=(stage.stderr, err, cv), daemon=True),
               threading.Thread(target=_lines, args=(stage.stdout, out, cv), daemon=True),
               threading.Thread(target=_lines, args=(recorder.stderr, rec_err, cv), daemon=True),
               threading.Thread(target=_lines, args=(recorder.stdout, rec_out, cv), daemon=True)]
    for t in threads:
        t.start()
    session = None
    try:
        with cv:
            assert cv.wait_for(lambda: any("stage footage" in ln for ln in err) or stage.poll() is not None, 60), err
            assert cv.wait_for(lambda: any("recording" in ln for ln in rec_err) or recorder.poll() is not None,
                               60), rec_err
        assert stage.poll() is None, "\n".join(err)
        assert recorder.poll() is None, "\n".join(rec_err)
        reg = SchemaRegistry.default()
        got: dict[str, list] = {"footage/markers_mm": [], "footage/markers": []}
        session = open_session(BusConfig(connect=(stage_ep,), listen=(), multicast=False))
        subs = []
        for name in got:
            tname = keys.stream(name).type_name
            subs.append(session.declare_subscriber(
                keys.data_key(ROBOT, name),
                lambda s, name=name, tname=tname: got[name].append(reg.decode(tname, s.payload.to_bytes()))))
        stream = subprocess.run(softtwin_cmd("camera", "stream", "--video", str(video), "--robot", ROBOT,
                                             "--start-ns", str(START_NS), "--realtime", "--wait-subscriber", "30",
                                             "--no-multicast", "--listen", f"tcp/127.0.0.1:{free_port()}",
                                             "--connect", stage_ep, "--connect", rec_ep),
                                capture_output=True, text=True, timeout=120)
        assert stream.returncode == 0 and "Traceback" not in stream.stderr, stream.stderr
        summary = json.loads(stream.stdout.strip().splitlines()[-1])
        assert summary["published"] == N and summary["reencoded"] == 0 and summary["corrupt"] == 0
        deadline = time.monotonic() + 30
        while len(got["footage/markers_mm"]) < N and time.monotonic() < deadline:
            time.sleep(0.05)
        mm = got["footage/markers_mm"]
        assert len(mm) == N and len(got["footage/markers"]) == N
        stamps = [stamp_to_ns(m["header"]["stamp"]) for m in mm]
        expected = [START_NS + round(k * 1e9 / 30) for k in range(N)]
        assert max(abs(a - b) for a, b in zip(stamps, expected)) <= 1_000   # container times, ns rounding
        errors = []
        for k, m in enumerate(mm):
            assert m["units"] == "mm" and m["dims"] == 3 and m["source"] == "footage"
            assert list(m["ids"]) == list(range(6))
            pos = np.asarray(m["positions"]).reshape(-1, 3)
            errors.append(np.linalg.norm(pos[:, :2] - truth[k], axis=1))
        errors = np.concatenate(errors)
        print(f"video -> footage stage: {N} frames, mean {errors.mean():.4f} mm, max {errors.max():.4f} mm")
        assert errors.mean() < 0.15 and errors.max() < 0.6
    finally:
        if session is not None:
            session.close()
        for proc in (recorder, stage):
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        for t in threads:
            t.join(timeout=5)
    assert stage.returncode == 0 and "Traceback" not in "\n".join(err), "\n".join(err)
    footage = json.loads(out[-1])["footage"]
    assert footage["in"] == N and footage["out"] == N
    # the recording holds the frames, the markers in mm and the camera model (attached by file name)
    assert recorder.returncode == 0 and "Traceback" not in "\n".join(rec_err), "\n".join(rec_err)
    counts = {}
    with open(rec_path, "rb") as f:
        summary = make_reader(f).get_summary()
        for cid, n in summary.statistics.channel_message_counts.items():
            counts[summary.channels[cid].topic] = n
    assert counts.get(keys.data_key(ROBOT, "camera/image")) == N, counts
    assert counts[keys.data_key(ROBOT, "footage/markers_mm")] == N
    np.testing.assert_allclose(model_from_recording(rec_path).tvec_mm, CameraModel.for_sim().tvec_mm)
