"""The footage stage core on JPEG frames of the virtual camera, and on garbage."""

import numpy as np

from softtwin.footage.stage import FootageCore
from softtwin.msgs import SchemaRegistry, header
from softtwin.profiles import load_profile
from softtwin.sim.actuator import VirtualActuator
from softtwin.sim.camera import CameraRenderer, encode_jpeg


def frames(n=5):
    profile = load_profile("bellows-finger")
    act = VirtualActuator(profile, seed=4)
    cam = CameraRenderer(seed=4)
    for i in range(n * 10):
        s = act.step_auto(0.01, t_ns=1_000_000_000 + i * 10_000_000)
        if i % 10 == 9:
            frame = cam.render_sample(s)
            yield s.t_ns, frame, encode_jpeg(frame.image, 90)


def test_markers_from_jpeg_frames_with_stable_ids():
    core = FootageCore()
    reg = SchemaRegistry.default()
    for t_ns, frame, jpeg in frames():
        msg = {"header": header(t_ns, "camera"), "format": "jpeg", "data": jpeg}
        msg = reg.decode("sensor_msgs/msg/CompressedImage", reg.encode("sensor_msgs/msg/CompressedImage", msg))
        out = core.step(msg)
        assert out is not None and set(out) == {"footage/markers"}   # no camera model: pixels only
        out = out["footage/markers"]
        assert out["units"] == "px"
        pos = np.asarray(out["positions"]).reshape(-1, 2)
        assert pos.shape == frame.markers_px.shape
        assert np.mean(np.linalg.norm(pos - frame.markers_px, axis=1)) < 1.0
        assert list(out["ids"]) == list(range(len(pos)))
        reg.encode("softtwin_msgs/msg/MarkerSet", out)
    assert core.counters.out == 5


def test_garbage_frames_are_counted_not_raised():
    core = FootageCore()
    for data in (b"", b"not a jpeg", bytes(1000), np.random.default_rng(0).bytes(5000)):
        assert core.step({"header": header(1, "camera"), "format": "jpeg", "data": data}) is None
    assert core.counters.undecodable == 4
