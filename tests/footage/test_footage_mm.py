"""The footage stage in mm: virtual-camera frames -> markers on the bending plane with the profile's ids."""

import numpy as np
import pytest

from softtwin import keys
from softtwin.camera.model import CameraModel
from softtwin.footage.stage import FootageCore, MmConfig
from softtwin.msgs import SchemaRegistry, header
from softtwin.pipeline.runner import make_core
from softtwin.profiles import load_profile
from softtwin.rigs.bellows import BELLOWS_STAGES
from softtwin.rigs.config import PipelineConfig, camera_model_of
from softtwin.sim.actuator import VirtualActuator
from softtwin.sim.camera import CameraConfig, CameraRenderer, encode_jpeg

PROFILE = load_profile("bellows-finger")


def jpeg_frames(n, seed=3, every=10):
    act = VirtualActuator(PROFILE, seed=seed)
    cam = CameraRenderer(seed=seed)
    for i in range(n * every):
        s = act.step_auto(0.01, t_ns=2_000_000_000 + i * 10_000_000)
        if i % every == every - 1:
            frame = cam.render_sample(s)
            yield s, frame, encode_jpeg(frame.image, 90)


def mm_core():
    return FootageCore(camera_model=CameraModel.for_sim(), mm=MmConfig.from_profile(PROFILE))


def test_markers_in_mm_with_profile_ids_and_frame_stamps():
    core = mm_core()
    reg = SchemaRegistry.default()
    errors = []
    for s, _frame, jpeg in jpeg_frames(40):
        out = core.step({"header": header(s.t_ns, "camera"), "format": "jpeg", "data": jpeg})
        mm = out["footage/markers_mm"]
        back = reg.decode(keys.stream("footage/markers_mm").type_name,
                          reg.encode(keys.stream("footage/markers_mm").type_name, mm))
        assert back["units"] == "mm" and back["dims"] == 3 and back["source"] == "footage"
        assert back["header"]["frame_id"] == "base"
        assert back["header"]["stamp"] == header(s.t_ns, "x")["stamp"]
        assert list(back["ids"]) == list(range(PROFILE.markers.count))
        pos = np.asarray(back["positions"]).reshape(-1, 3)
        assert np.all(pos[:, 2] == 0)
        errors.append(np.linalg.norm(pos[:, :2] - s.markers_mm, axis=1))
        # pixels are ordered base to tip too
        px = np.asarray(out["footage/markers"]["positions"]).reshape(-1, 2)
        np.testing.assert_allclose(core.camera_model.pixels_to_base_mm(px)[:, :2], pos[:, :2], atol=1e-9)
    errors = np.concatenate(errors)
    print(f"mm error through JPEG, 40 frames: mean {errors.mean():.4f} mm, max {errors.max():.4f} mm")
    assert errors.mean() < 0.1
    assert core.counters.out_mm == 40


def _covered(image, frame, ids):
    """The frame with the given markers painted over with the strip colour."""
    import cv2
    img = image.copy()
    for i in ids:
        u, v = frame.markers_px[i]
        cv2.circle(img, (int(round(u)), int(round(v))), 14, (48, 36, 52), -1)
    return img


def test_missing_markers_keep_their_ids_and_no_mm_before_a_complete_frame():
    frames = list(jpeg_frames(3))
    s0, f0, _ = frames[0]
    core = mm_core()
    partial = encode_jpeg(_covered(f0.image, f0, [2]), 95)
    out = core.step({"header": header(s0.t_ns, "camera"), "format": "jpeg", "data": partial})
    assert "footage/markers" in out and "footage/markers_mm" not in out
    assert core.counters.incomplete_mm == 1
    s1, f1, jpeg1 = frames[1]
    assert list(core.step({"header": header(s1.t_ns, "camera"), "data": jpeg1})["footage/markers_mm"]["ids"]) \
        == list(range(6))
    s2, f2, _ = frames[2]
    out = core.step({"header": header(s2.t_ns, "camera"), "data": encode_jpeg(_covered(f2.image, f2, [1, 4]), 95)})
    mm = out["footage/markers_mm"]
    assert list(mm["ids"]) == [0, 2, 3, 5]
    pos = np.asarray(mm["positions"]).reshape(-1, 3)[:, :2]
    np.testing.assert_allclose(pos, s2.markers_mm[[0, 2, 3, 5]], atol=0.2)


def test_frame_of_another_size_is_not_converted():
    import cv2
    core = mm_core()
    s, frame, _ = next(jpeg_frames(1))
    big = cv2.resize(frame.image, (1280, 960))
    out = core.step({"header": header(s.t_ns, "camera"), "data": encode_jpeg(big, 90)})
    assert "footage/markers" in out and "footage/markers_mm" not in out
    assert core.counters.size_mismatch == 1


def test_runner_wiring(tmp_path):
    assert BELLOWS_STAGES["footage"].output_streams == ("footage/markers", "footage/markers_mm")
    assert keys.stream("footage/markers_mm").recorded
    sim = make_core("footage", PROFILE, PipelineConfig(source="sim", stages=("footage",)))
    assert sim.camera_model is not None and sim.camera_model.origin == "sim"
    assert make_core("footage", PROFILE, PipelineConfig(source="none", stages=("footage",))).camera_model is None
    path = tmp_path / "cam.json"
    CameraModel.for_sim(CameraConfig(distance_mm=250.0)).save(path)
    loaded = camera_model_of(PipelineConfig(source="none", camera_model=str(path)))
    assert loaded.tvec_mm[2] != CameraModel.for_sim().tvec_mm[2]
    with pytest.raises(ValueError, match="no such file"):
        camera_model_of(PipelineConfig(source="none", camera_model=str(tmp_path / "missing.json")))
    with pytest.raises(ValueError, match="MmConfig"):
        FootageCore(camera_model=CameraModel.for_sim())


def test_mm_bench_figures():
    from softtwin_bench.footage import run_mm_bench

    r = run_mm_bench(seconds=0.05, n_frames=20)
    assert r["frames"] == r["frames_in_mm"] == 20
    assert r["conversion_fps"] > 0 and r["step_with_mm_fps"] > 0 and r["step_pixels_only_fps"] > 0
    assert 0 < r["mean_error_mm"] < 0.1
