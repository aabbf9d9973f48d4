"""`softtwin run --camera video:FILE|device:N`: a real camera source instead of the virtual camera."""

from __future__ import annotations

import json

import pytest
from camvideo_helpers import write_virtual_video

from softtwin.bus.ports import free_port
from softtwin.pipeline.model_setup import ensure_model
from softtwin.profiles import load_profile
from st_helpers import run_softtwin

pytestmark = pytest.mark.e2e


def _flags():
    return ["--no-multicast", "--listen", f"tcp/127.0.0.1:{free_port()}"]


def test_run_with_a_video_camera(tmp_path, tmp_path_factory):
    # one small model per test session, shared by the camera tests that need one (ensure_model reuses it)
    shared = tmp_path_factory.getbasetemp() / "camera-tests-model"
    shared.mkdir(exist_ok=True)
    model, _ = ensure_model(load_profile("bellows-finger"), shared / "m.onnx", n=300, say=lambda _m: None)
    video = tmp_path / "v.avi"
    write_virtual_video(video, n=30)
    r = run_softtwin("run", "--model", str(model), "--camera", f"video:{video}", "--camera-model", "sim",
                     "--robot", "camrun", "--duration", "4", "--mesh-vertices", "1000", *_flags(), cwd=tmp_path)
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    assert summary["camera"]["frames"] == 30 and summary["camera"]["reencoded"] == 0
    # frames still queued for the footage thread at the end are not waited for (a loaded machine steps fewer)
    assert 0 < summary["footage"]["in"] <= 30
    assert summary["footage"]["in"] - 1 <= summary["footage"]["out"] <= summary["footage"]["in"]
    assert summary["source"]["out"] > 0          # the virtual actuator still runs, without its camera
    r = run_softtwin("run", "--model", str(model), "--camera", "device:99", "--robot", "camrun", "--duration", "1",
                     *_flags(), cwd=tmp_path)
    assert r.returncode == 2 and "no such camera device 99" in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_bad_camera_specs(tmp_path):
    from softtwin.camera.capture import CaptureError
    from softtwin.msgs import SchemaRegistry
    from softtwin.pipeline.runner import PipelineConfig
    from softtwin.sources.live import CameraSource

    with pytest.raises(ValueError, match="device:N or video:FILE"):
        PipelineConfig(camera="webcam")
    for camera, message in [("video:", "device:N or video:FILE"), (f"video:{tmp_path / 'none.avi'}", "no such file"),
                            ("device:x", "device number"), ("device:99", "no such camera device 99")]:
        with pytest.raises(CaptureError, match=message):
            CameraSource(None, "camrun", SchemaRegistry.default(), camera)
