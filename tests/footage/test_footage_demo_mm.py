"""A demo recording holds footage/markers_mm and its camera model, and the mm truth from footage
matches the virtual actuator's exact truth at the same stamps."""

from __future__ import annotations

import json

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from softtwin.bench.ports import free_port
from softtwin.camera.model import ATTACHMENT_NAME, CameraModel, model_from_session
from softtwin.pipeline.model_setup import ensure_model
from softtwin.profiles import load_profile
from st_helpers import run_softtwin

pytestmark = pytest.mark.e2e


def _model(tmp_path_factory):
    # one small model per test session, shared by the camera tests that need one (ensure_model reuses it)
    shared = tmp_path_factory.getbasetemp() / "camera-tests-model"
    shared.mkdir(exist_ok=True)
    model, _ = ensure_model(load_profile("bellows-finger"), shared / "m.onnx", n=300, say=lambda _m: None)
    return model


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """(model, recording, demo summary) of a 3 s demo as robot fmm."""
    model = _model(tmp_path_factory)
    folder = tmp_path_factory.mktemp("demo-mm")
    rec = folder / "demo.mcap"
    r = run_softtwin("demo", "--duration", "3", "--mesh-vertices", "1000", "--model", str(model), "--robot", "fmm",
                     "-o", str(rec), "--json", "--no-multicast", "--listen", f"tcp/127.0.0.1:{free_port()}",
                     cwd=folder)
    assert r.returncode == 0, r.stderr
    return model, rec, json.loads(r.stdout)


def test_demo_records_markers_mm_and_the_camera_model(demo):
    _model_path, rec, demo_summary = demo
    with open(rec, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        attachments = [(a.name, a.media_type, a.data) for a in reader.iter_attachments()]
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        truth, footage = {}, {}
        for _s, channel, _m, msg in reader.iter_decoded_messages(topics=["softtwin/fmm/truth/markers",
                                                                          "softtwin/fmm/footage/markers_mm"]):
            t = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            pos = np.asarray(msg.positions).reshape(-1, msg.dims)[:, :2]
            (truth if channel.topic.endswith("truth/markers") else footage)[t] = (list(msg.ids), pos, msg)
    assert ATTACHMENT_NAME in [a[0] for a in attachments]
    cam = model_from_session(attachments, meta["softtwin.session"])
    np.testing.assert_allclose(cam.tvec_mm, CameraModel.for_sim().tvec_mm)
    assert CameraModel.from_json(meta["softtwin.session"]["camera_model"]).origin == "sim"
    assert len(footage) >= 10        # about 30 frames/s for 3 s on an idle machine; fewer when it is loaded
    errors = []
    for t, (ids, pos, msg) in footage.items():
        assert msg.units == "mm" and msg.dims == 3 and msg.source == "footage" and ids == list(range(6))
        assert t in truth                     # the camera frame's stamp is a sensor sample's stamp
        errors.append(np.linalg.norm(pos - truth[t][1], axis=1))
    errors = np.concatenate(errors)
    print(f"demo: footage/markers_mm vs truth/markers over {len(footage)} frames: mean {errors.mean():.4f} mm, "
          f"p95 {np.percentile(errors, 95):.4f} mm, max {errors.max():.4f} mm")
    assert errors.mean() < 0.15
    stages = {s["stage"]: s for s in demo_summary["stages"]}
    # the demo's summary is taken while queued frames may still be stepped (and recorded) afterwards
    assert 0 < stages["footage"]["out"] <= len(footage)


def test_replay_source_uses_the_recorded_camera_model(demo, tmp_path):
    """`softtwin run --source replay:FILE` replays the camera frames too, and the footage stage maps them
    to mm with the model recorded in the session."""
    import argparse

    from softtwin.camera.model import model_from_recording
    from softtwin.cli.pipeline import _setup
    from softtwin.pipeline.runner import camera_model_of

    model, rec, demo_summary = demo
    # the replay sends every recorded frame, some of which the demo's summary (taken while frames were
    # still queued for its footage thread) had not counted yet
    with open(rec, "rb") as f:
        summary_counts = make_reader(f).get_summary()
    frames = sum(summary_counts.statistics.channel_message_counts[c.id] for c in summary_counts.channels.values()
                 if c.topic.endswith("/camera/image"))
    assert model_from_recording(rec).origin == "sim"
    assert model_from_recording(tmp_path / "missing.mcap") is None
    (tmp_path / "junk.mcap").write_bytes(b"junk")
    assert model_from_recording(tmp_path / "junk.mcap") is None
    args = argparse.Namespace(profile="bellows-finger", robot="fmm", model=model, mesh_vertices=1000, mesh_rate=30.0,
                              seed=0, rate=None, camera_model=None, camera=None, source=f"replay:{rec}")
    _profile, _robot, config = _setup(args, ("ffnn", "shape", "skin", "footage"), "none", 0.0)
    assert camera_model_of(config).origin == "sim"
    r = run_softtwin("run", "--source", f"replay:{rec}", "--robot", "fmm", "--duration", "5", "--mesh-vertices",
                     "1000", "--model", str(model), "--no-multicast", "--listen", f"tcp/127.0.0.1:{free_port()}",
                     cwd=tmp_path)
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    # frames still queued for the footage thread when the replay ends are not waited for: on a loaded
    # machine only part of them is stepped, so no count is asserted beyond "replayed and all converted"
    assert 0 < summary["footage"]["in"] <= frames
    assert summary["footage"]["in"] - 1 <= summary["footage"]["out"] <= summary["footage"]["in"]   # one in flight
