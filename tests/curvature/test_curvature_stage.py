"""The camera radius stage core: CompressedImage messages in, Curvature messages out (pure step)."""

from __future__ import annotations

import numpy as np
import pytest

from softtwin import msgs
from softtwin.curvature.fit import DEGENERATE, OK, STRAIGHT
from softtwin.curvature.render import FlexCamera
from softtwin.curvature.stage import CurvatureCore
from softtwin.sim.camera import encode_jpeg


@pytest.fixture(scope="module")
def cam() -> FlexCamera:
    return FlexCamera(seed=11)


def _frame(cam, k, t_ns, fmt="jpeg"):
    return {"header": msgs.header(t_ns, "camera"), "format": fmt, "data": encode_jpeg(cam.render(k, 100.0))}


def test_frames_give_curvature_messages_with_the_frame_stamp(cam):
    reg = msgs.SchemaRegistry.default()
    core = CurvatureCore(camera_model=cam.camera_model)
    assert core.outputs == ("camera/radius",)
    t0 = 1_765_000_000_123_456_789
    for i, radius_mm in enumerate((45.0, 90.0, 180.0)):
        out = core.step(_frame(cam, 1 / radius_mm, t0 + i))
        back = reg.decode(msgs.CURVATURE, reg.encode(msgs.CURVATURE, out))
        assert back["status"] == OK and back["source"] == "camera"
        assert abs(back["radius_mm"] - radius_mm) / radius_mm < 0.02
        assert back["curvature_per_mm"] == pytest.approx(1 / back["radius_mm"])
        assert msgs.stamp_to_ns(back["header"]["stamp"]) == t0 + i and back["header"]["frame_id"] == "camera"
        assert back["point_count"] > 100 and len(back["centre_px"]) == 2
    out = core.step(_frame(cam, 0.0, t0 + 9))
    assert out["status"] == STRAIGHT and out["radius_mm"] == 0.0 and out["curvature_per_mm"] == 0.0
    assert len(out["centre_px"]) == 0
    assert (core.counters.frames, core.counters.ok, core.counters.straight) == (4, 3, 1)


def test_default_camera_model_is_the_flex_cameras(cam):
    out = CurvatureCore().step(_frame(cam, 1 / 70, 5))
    assert out["status"] == OK and abs(out["radius_mm"] - 70) < 1.4


def test_garbage_frames_are_degenerate_and_counted(cam):
    reg = msgs.SchemaRegistry.default()
    core = CurvatureCore(camera_model=cam.camera_model)
    bad = [{"header": msgs.header(1, "camera"), "format": "jpeg", "data": b""},
           {"header": msgs.header(2, "camera"), "format": "jpeg", "data": b"\xff\xd8\xff\xe0 not really a jpeg"},
           {"header": msgs.header(3, "camera"), "format": "jpeg", "data": np.arange(50, dtype=np.uint8)},
           {"header": msgs.header(4, "camera"), "format": "rgb8", "data": encode_jpeg(cam.render(0.02, 100.0))},
           _frame(cam, 0.02, 5, fmt="jpeg")]
    bad[-1]["data"] = bad[-1]["data"][: len(bad[-1]["data"]) // 3]     # truncated JPEG: no actuator found whole
    for m in bad[:4]:
        out = core.step(m)
        reg.encode(msgs.CURVATURE, out)
        assert out["status"] == DEGENERATE and out["radius_mm"] == 0.0
    assert core.counters.undecodable == 4 and core.counters.degenerate == 4
    out = core.step({"data": b"", "format": "jpeg"})          # no header at all
    assert out["status"] == DEGENERATE and msgs.stamp_to_ns(out["header"]["stamp"]) == 0
    core.step(bad[-1])
    assert core.counters.frames == 6
    blank = {"header": msgs.header(6, "camera"), "format": "jpeg", "data": encode_jpeg(cam.render_empty())}
    assert core.step(blank)["status"] == DEGENERATE
    small = {"header": msgs.header(7, "camera"), "format": "jpeg",
             "data": encode_jpeg(cam.render(0.02, 100.0)[:360, :640].copy())}
    assert core.step(small)["status"] == DEGENERATE and core.counters.size_mismatch == 1
    assert "640x360" in core.counters.last_reason
    assert core.step({"header": msgs.header(8, "camera"),
                      "format": "jpeg", "data": "text, not bytes"})["status"] == DEGENERATE
