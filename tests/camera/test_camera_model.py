"""CameraModel: footage pixels <-> base-frame mm, its file format, and the real-rig construction."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from conftest import BOARD, render_board, sim_calibration, sim_renderer
from softtwin.camera.calibration import find_corners
from softtwin.camera.model import CameraModel, CameraModelError
from softtwin.footage.markers import extract_markers
from softtwin.profiles import load_profile
from softtwin.sim.actuator import VirtualActuator
from softtwin.sim.camera import CameraConfig, CameraRenderer


def test_round_trip_on_the_sim_camera():
    model = CameraModel.for_sim(CameraConfig())
    ren = CameraRenderer(CameraConfig(noise_sigma=0.0))
    rng = np.random.default_rng(0)
    px = rng.uniform([0, 0], [640, 480], (300, 2))
    mm = model.pixels_to_base_mm(px)
    assert mm.shape == (300, 3) and np.all(mm[:, 2] == 0.0)
    np.testing.assert_allclose(model.base_mm_to_pixels(mm), px, atol=1e-5)
    np.testing.assert_allclose(mm[:, :2], ren.unproject_to_plane(px), atol=1e-5)
    pts = np.column_stack([rng.uniform(-20, 120, 100), rng.uniform(-20, 80, 100), np.zeros(100)])
    np.testing.assert_allclose(model.base_mm_to_pixels(pts), ren.project(pts), atol=1e-6)
    np.testing.assert_allclose(model.base_mm_to_pixels(pts[:, :2]), ren.project(pts), atol=1e-6)
    np.testing.assert_allclose(model.pixels_to_base_mm(ren.project(pts)), pts, atol=1e-5)
    # off the plane the projection is still the renderer's
    p3 = pts + [0.0, 0.0, -20.0]
    np.testing.assert_allclose(model.base_mm_to_pixels(p3), ren.project(p3), atol=1e-6)
    assert model.pixels_to_base_mm(np.zeros((0, 2))).shape == (0, 3)
    assert model.base_mm_to_pixels(np.zeros((0, 3))).shape == (0, 2)


def test_a_different_sim_pose_is_still_exact():
    cfg = CameraConfig(distance_mm=260.0, yaw_rad=-0.2, pitch_rad=0.15, roll_rad=-0.4, target_mm=(40.0, 20.0, 0.0))
    model = CameraModel.for_sim(cfg)
    ren = CameraRenderer(cfg)
    pts = np.random.default_rng(5).uniform([-10, -10], [110, 70], (50, 2))
    np.testing.assert_allclose(model.pixels_to_base_mm(ren.project(pts))[:, :2], pts, atol=1e-5)
    np.testing.assert_allclose(model.camera_centre_mm, -ren.R.T @ ren.t, atol=1e-9)


def test_virtual_frames_markers_back_to_mm():
    """Markers extracted from rendered frames (exact truth from the actuator) land on the truth in mm."""
    profile = load_profile("bellows-finger")
    act = VirtualActuator(profile, seed=11)
    cam = CameraRenderer(seed=11)
    model = CameraModel.for_sim(cam.config)
    errors = []
    for i in range(600):
        s = act.step_auto(0.01, t_ns=i * 10_000_000)
        if i % 10:
            continue
        det = extract_markers(cam.render_sample(s).image)
        assert len(det) == profile.markers.count
        mm = model.pixels_to_base_mm(det.markers_px)
        errors.append(np.linalg.norm(mm[:, :2] - np.asarray(s.markers_mm), axis=1))
    errors = np.concatenate(errors)
    print(f"footage mm error over {len(errors) // profile.markers.count} virtual frames: "
          f"mean {errors.mean():.4f} mm, max {errors.max():.4f} mm")
    assert errors.mean() < 0.1 and errors.max() < 0.5


def test_json_round_trip_and_files(tmp_path):
    model = CameraModel.for_sim()
    back = CameraModel.from_json(model.to_json())
    np.testing.assert_array_equal(back.rvec, model.rvec)
    np.testing.assert_array_equal(back.tvec_mm, model.tvec_mm)
    np.testing.assert_array_equal(back.calibration.camera_matrix, model.calibration.camera_matrix)
    assert back.origin == "sim" and back.calibration.image_size == (640, 480)
    path = tmp_path / "cam.json"
    model.save(path)
    px = np.array([[100.0, 200.0], [320.0, 240.0]])
    np.testing.assert_array_equal(CameraModel.load(path).pixels_to_base_mm(px), model.pixels_to_base_mm(px))
    assert json.loads(path.read_text())["format"] == "softtwin.camera-model"


@pytest.mark.parametrize("text, message", [
    ("", "not valid JSON"),
    (b"\xff\xfe\x00garbage", "not valid JSON"),
    ("[1, 2]", "expected a JSON object"),
    ('{"format": "softtwin.camera-calibration", "version": 1}', "not a camera model"),
    ('{"format": "softtwin.camera-model", "version": 7}', "unsupported version"),
    ('{"format": "softtwin.camera-model", "version": 1}', "missing field 'calibration'"),
])
def test_garbage_json(text, message):
    with pytest.raises(CameraModelError, match=message):
        CameraModel.from_json(text)


def test_garbage_fields_and_files(tmp_path):
    good = CameraModel.for_sim().to_dict()
    for mutate, message in [
        (lambda d: d["base_in_camera"].update(rvec=[1, 2]), "rvec must be 3 finite numbers"),
        (lambda d: d["base_in_camera"].update(tvec_mm=[0, 0, float("nan")]), "tvec_mm must be 3 finite"),
        (lambda d: d["base_in_camera"].pop("tvec_mm"), "missing field 'tvec_mm'"),
        (lambda d: d.update(base_in_camera=3), "base_in_camera must be an object"),
        (lambda d: d["calibration"].update(camera_matrix=[[1, 2]]), "camera_matrix must be a finite 3x3"),
        (lambda d: d["calibration"].update(format="x"), "not a camera calibration"),
        (lambda d: d["base_in_camera"].update(rvec=[0, 0, 0], tvec_mm=[0, 0, 0]), "camera lies in the bending plane"),
    ]:
        d = json.loads(json.dumps(good))
        mutate(d)
        with pytest.raises(CameraModelError, match=message):
            CameraModel.from_json(json.dumps(d), source="cam.json")
    with pytest.raises(CameraModelError, match="no such file"):
        CameraModel.load(tmp_path / "missing.json")
    with pytest.raises(CameraModelError, match="is a directory"):
        CameraModel.load(tmp_path)
    (tmp_path / "bin.json").write_bytes(bytes(range(256)))
    with pytest.raises(CameraModelError, match="not valid JSON"):
        CameraModel.load(tmp_path / "bin.json")
    model = CameraModel.for_sim()
    with pytest.raises(ValueError, match=r"shape \(N, 2\)"):
        model.pixels_to_base_mm(np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r"shape \(N, 3\)"):
        model.base_mm_to_pixels(np.zeros(3))


def test_rays_that_miss_the_plane_are_nan():
    # camera looking along the plane's normal direction tilted so that the top rows see the horizon
    cfg = CameraConfig(pitch_rad=-1.45)
    model = CameraModel.for_sim(cfg)
    mm = model.pixels_to_base_mm(np.array([[320.0, 0.0], [320.0, 479.0]]))
    assert np.isnan(mm).any() and np.isfinite(mm).any()


def _board_scene():
    """A renderer whose world frame is the board frame, the rendered board, and its true corners."""
    rvec, tvec = (0.25, 0.3, 0.2), (-120.0, -60.0, 500.0)
    ren = sim_renderer(rvec, tvec)
    return ren, sim_calibration(ren.config), render_board(ren)


@pytest.mark.parametrize("base_in_board", [(0.0, 0.0, 0.0), (45.0, 30.0, 0.0), (60.0, 90.0, math.radians(30))])
def test_from_board_image(base_in_board):
    ren, cal, image = _board_scene()
    model = CameraModel.from_board(cal, image, BOARD, base_in_board)
    assert model.origin == "board"
    x0, y0, a = base_in_board
    pts_board = np.random.default_rng(2).uniform([0, 0], [210, 150], (50, 2))
    px = ren.project(pts_board)
    c, s = math.cos(a), math.sin(a)
    expected = (pts_board - [x0, y0]) @ np.array([[c, -s], [s, c]])   # R^T (p - o), row vectors
    got = model.pixels_to_base_mm(px)
    np.testing.assert_allclose(got[:, :2], expected, atol=0.3)
    np.testing.assert_allclose(model.base_mm_to_pixels(got), px, atol=1e-4)
    # from the detected corners, the same model
    corners = find_corners(image, BOARD)
    again = CameraModel.from_board(cal, corners, BOARD, base_in_board)
    np.testing.assert_allclose(again.pixels_to_base_mm(px), got, atol=1e-6)


def test_from_board_errors(tmp_path):
    ren, cal, image = _board_scene()
    with pytest.raises(CameraModelError, match="board was not found"):
        CameraModel.from_board(cal, np.full((480, 640), 200, np.uint8), BOARD)
    with pytest.raises(CameraModelError, match="expected a board image or 48 corners"):
        CameraModel.from_board(cal, np.zeros((5, 2)), BOARD)
    with pytest.raises(CameraModelError, match="base_in_board must be"):
        CameraModel.from_board(cal, image, BOARD, ("a", 0, 0))
    with pytest.raises(CameraModelError, match="base_in_board must be finite"):
        CameraModel.from_board(cal, image, BOARD, (float("inf"), 0, 0))
    with pytest.raises(CameraModelError, match="no such file"):
        CameraModel.from_board(cal, tmp_path / "none.png", BOARD)
    cv2.imwrite(str(tmp_path / "board.png"), image)
    model = CameraModel.from_board(cal, tmp_path / "board.png", BOARD)
    assert np.isfinite(model.tvec_mm).all()


def test_model_from_session():
    from softtwin.camera.model import ATTACHMENT_NAME, model_from_session

    other = CameraModel.for_sim(CameraConfig(distance_mm=300.0))
    got = model_from_session([("x.onnx", "application/onnx", b"\0"), (ATTACHMENT_NAME, "application/json",
                                                                       other.to_json().encode())], {})
    np.testing.assert_allclose(got.tvec_mm, other.tvec_mm)
    got = model_from_session([("calib.json", "application/json", b'{"format": "softtwin.camera-calibration"}'),
                              ("rig-cam.json", "application/json", other.to_json().encode())], {})
    np.testing.assert_allclose(got.tvec_mm, other.tvec_mm)
    got = model_from_session([], {"camera_model": other.to_json()})
    np.testing.assert_allclose(got.tvec_mm, other.tvec_mm)
    got = model_from_session([], {"pipeline": json.dumps({"source": "sim"})})
    np.testing.assert_allclose(got.tvec_mm, CameraModel.for_sim().tvec_mm)
    assert model_from_session([], {"pipeline": json.dumps({"source": "serial:/dev/ttyUSB0"})}) is None
    assert model_from_session([], {"pipeline": "{not json"}) is None
    assert model_from_session([], {}) is None
    with pytest.raises(CameraModelError, match="attachment camera_model.json: not valid JSON"):
        model_from_session([(ATTACHMENT_NAME, "application/json", b"{")], {})
