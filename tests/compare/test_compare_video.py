"""`softtwin compare --video`: footage without stamps, filmed with a known offset from the recording.

The recording holds reconstructed markers (the virtual truth plus noise); the video is the
virtual camera's rendering of the same motion, starting OFFSET_S after the first stamp, as an
MJPG .avi with no stamps. The offset must come back within one frame, and errors with the right
offset must be small and clearly smaller than with a wrong one."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from softtwin import keys
from softtwin.cli.main import main
from softtwin.msgs import SchemaRegistry, header
from softtwin.profiles import load_profile
from softtwin.record.writer import Received, SessionWriter, WriterConfig
from softtwin.sim.actuator import VirtualActuator
from softtwin.sim.camera import CameraRenderer

OFFSET_S = 3.21
FPS = 25.0
RATE_HZ = 100.0
T0_NS = 1_750_000_000_000_000_000


def _session(tmp: Path, seconds: float = 22.0, video_s: float = 14.0, pipeline_source: str = "sim"):
    profile = load_profile("bellows-finger")
    sim = VirtualActuator(profile, seed=11)
    cam = CameraRenderer(seed=2)
    reg = SchemaRegistry.default()
    meta = {"profile": profile.name, "robot": "f1", "pipeline": json.dumps({"source": pipeline_source})}
    writer = SessionWriter(WriterConfig(output=tmp / "rec.mcap", fsync=False), reg, "sid-video", meta)
    video = cv2.VideoWriter(str(tmp / "footage.avi"), cv2.VideoWriter_fourcc(*"MJPG"), FPS,
                            (cam.config.width, cam.config.height))
    rng = np.random.default_rng(0)
    key = keys.data_key("f1", "markers")
    type_name = keys.stream("markers").type_name
    every = int(RATE_HZ / FPS)
    first_frame_step = int(round(OFFSET_S * RATE_HZ))
    frames = 0
    for i in range(int(seconds * RATE_HZ)):
        t_ns = T0_NS + int(i * 1e9 / RATE_HZ)
        s = sim.step_auto(1.0 / RATE_HZ, t_ns=t_ns)
        pred = np.asarray(s.markers_mm) + rng.normal(0.0, 0.15, np.shape(s.markers_mm))
        pred[0] = s.markers_mm[0]
        msg = {"header": header(t_ns, "base"), "source": "ffnn", "units": "mm", "dims": 2,
               "ids": np.arange(len(pred), dtype=np.uint32), "positions": pred.ravel(),
               "confidence": np.zeros(0, dtype=np.float32)}
        writer.write(Received(t_ns + 500_000, key, reg.encode(type_name, msg), reg.zenoh_encoding(type_name), None,
                              t_ns))
        k = i - first_frame_step
        if k >= 0 and k % every == 0 and frames < video_s * FPS:
            video.write(cam.render_sample(s).image)
            frames += 1
    video.release()
    writer.finish({})
    return tmp / "rec.mcap", tmp / "footage.avi"


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    return _session(tmp_path_factory.mktemp("video"))


def _summary(folder: Path) -> dict:
    return json.loads((folder / "summary.json").read_text())


def test_auto_offset_recovers_the_injected_offset_within_one_frame(session, tmp_path):
    rec, video = session
    out = tmp_path / "auto"
    assert main(["compare", str(rec), "--video", str(video), "--auto-offset", "-o", str(out), "--no-progress"]) == 0
    s = _summary(out)
    assert abs(s["auto_offset"]["offset_s"] - OFFSET_S) < 1.0 / FPS, s["auto_offset"]
    assert s["truth"] == "video/markers_mm" and s["video"]["frames"] == int(14 * FPS)
    c = s["comparisons"][0]
    assert c["pairs"] > 0.9 * 14 * FPS
    assert c["markers"]["rmse"] < 1.0, c["markers"]


def test_given_offset_and_a_wrong_one(session, tmp_path):
    rec, video = session
    right, wrong = tmp_path / "right", tmp_path / "wrong"
    assert main(["compare", str(rec), "--video", str(video), "--video-offset", str(OFFSET_S), "-o", str(right),
                 "--no-progress", "--no-rrd"]) == 0
    assert main(["compare", str(rec), "--video", str(video), "--video-offset", str(OFFSET_S + 2.0), "-o", str(wrong),
                 "--no-progress", "--no-rrd"]) == 0
    r, w = _summary(right)["comparisons"][0], _summary(wrong)["comparisons"][0]
    assert r["markers"]["rmse"] < 1.0
    assert w["tip"]["rmse"] > 3 * r["tip"]["rmse"]


def test_video_that_ends_early_gives_a_partial_report(session, tmp_path, capsys):
    rec, video = session
    cut = tmp_path / "cut.avi"
    data = video.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    out = tmp_path / "cut"
    rc = main(["compare", str(rec), "--video", str(cut), "--video-offset", str(OFFSET_S), "-o", str(out),
               "--no-progress", "--no-rrd"])
    text = capsys.readouterr()
    assert "Traceback" not in text.err
    s = _summary(out)
    assert rc == 0 and s["comparisons"][0]["pairs"] > 0
    assert any("ended early" in n or "corrupt" in n for n in s["notes"]), s["notes"]
    assert s["video"]["frames"] < int(14 * FPS)


def test_no_camera_model_is_a_note_not_a_crash(tmp_path, capsys):
    rec, video = _session(tmp_path, seconds=8.0, video_s=4.0, pipeline_source="serial")
    out = tmp_path / "rep"
    rc = main(["compare", str(rec), "--video", str(video), "--auto-offset", "-o", str(out), "--no-progress"])
    assert rc == 1
    s = _summary(out)
    assert any("no camera model" in n for n in s["notes"]) and "auto_offset" in s


@pytest.mark.parametrize("content", [b"", b"this is not a video" * 100])
def test_not_a_video(session, tmp_path, capsys, content):
    rec, _video = session
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(content)
    assert main(["compare", str(rec), "--video", str(bad), "--auto-offset", "-o", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert "not a video" in err or "no frame" in err, err


def test_missing_video_and_bad_camera_model(session, tmp_path, capsys):
    rec, video = session
    assert main(["compare", str(rec), "--video", str(tmp_path / "none.avi"), "-o", str(tmp_path / "r")]) == 2
    assert "no such file" in capsys.readouterr().err
    bad = tmp_path / "cam.json"
    bad.write_text("{not json")
    assert main(["compare", str(rec), "--video", str(video), "--camera-model", str(bad),
                 "-o", str(tmp_path / "r2")]) == 2
    assert "camera model" in capsys.readouterr().err
