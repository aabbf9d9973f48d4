"""Camera calibration: the 14 real images, the virtual camera's known intrinsics, JSON round trip."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from conftest import BOARD, SIM_POSES, render_board, sim_renderer
from softtwin.camera.calibration import (
    BoardSpec,
    CalibrationError,
    CameraCalibration,
    calibrate,
    find_corners,
    load_image,
)
from softtwin.sim.camera import CameraConfig


def test_real_images_calibrate_under_one_pixel(real_result):
    cal = real_result.calibration
    assert real_result.not_found == ()
    assert len(cal.images) == 14 and len(cal.per_image_rms_px) == 14
    assert cal.image_size == (640, 480)
    assert cal.rms_px < 1.0, cal.rms_px
    assert max(cal.per_image_rms_px) < 1.0
    # 2 radial coefficients only
    assert cal.dist_coeffs.shape == (5,)
    assert cal.dist_coeffs[2] == cal.dist_coeffs[3] == cal.dist_coeffs[4] == 0.0
    # the virtual camera's defaults were fitted on these very images
    cfg = CameraConfig()
    assert cal.fx == pytest.approx(cfg.fx, rel=2e-3) and cal.fy == pytest.approx(cfg.fy, rel=2e-3)
    assert cal.cx == pytest.approx(cfg.cx, abs=1.0) and cal.cy == pytest.approx(cfg.cy, abs=1.0)
    # the overall RMS is the corner-weighted mean of the per-image ones (same corner count each)
    assert cal.rms_px == pytest.approx(np.sqrt(np.mean(np.square(cal.per_image_rms_px))), rel=1e-3)


def test_synthetic_corners_recover_known_intrinsics_exactly():
    cfg = CameraConfig()
    obj = BOARD.object_points()[:, :2].astype(np.float64)
    rng = np.random.default_rng(1)
    corners = []
    for rvec, tvec in SIM_POSES:
        px = sim_renderer(rvec, tvec).project(obj)
        corners.append(px + rng.normal(0.0, 0.05, px.shape))
    cal = calibrate(corners, (cfg.width, cfg.height), BOARD)
    assert cal.rms_px < 0.1
    assert cal.fx == pytest.approx(cfg.fx, rel=2e-3)
    assert cal.fy == pytest.approx(cfg.fy, rel=2e-3)
    assert cal.cx == pytest.approx(cfg.cx, abs=1.0)
    assert cal.cy == pytest.approx(cfg.cy, abs=1.0)
    assert cal.dist_coeffs[0] == pytest.approx(cfg.k1, abs=0.01)
    assert cal.dist_coeffs[1] == pytest.approx(cfg.k2, abs=0.05)


def test_rendered_boards_recover_known_intrinsics():
    cfg = CameraConfig()
    corners = []
    for rvec, tvec in SIM_POSES:
        ren = sim_renderer(rvec, tvec)
        c = find_corners(render_board(ren), BOARD)
        assert c is not None
        truth = ren.project(BOARD.object_points()[:, :2].astype(np.float64))
        assert np.max(np.linalg.norm(c - truth, axis=1)) < 0.3   # sub-pixel detection, same corner order
        corners.append(c)
    cal = calibrate(corners, (cfg.width, cfg.height), BOARD)
    assert cal.rms_px < 0.2
    assert cal.fx == pytest.approx(cfg.fx, rel=3e-3)
    assert cal.fy == pytest.approx(cfg.fy, rel=3e-3)
    assert cal.cx == pytest.approx(cfg.cx, abs=1.5)
    assert cal.cy == pytest.approx(cfg.cy, abs=1.5)
    assert cal.dist_coeffs[0] == pytest.approx(cfg.k1, abs=0.02)
    assert cal.dist_coeffs[1] == pytest.approx(cfg.k2, abs=0.1)


def test_json_round_trip(tmp_path, real_result):
    cal = real_result.calibration
    p = tmp_path / "calib.json"
    cal.save(p)
    back = CameraCalibration.load(p)
    np.testing.assert_array_equal(back.camera_matrix, cal.camera_matrix)
    np.testing.assert_array_equal(back.dist_coeffs, cal.dist_coeffs)
    assert back.image_size == cal.image_size and back.rms_px == cal.rms_px
    assert back.per_image_rms_px == cal.per_image_rms_px and back.images == cal.images
    assert back.rvecs == cal.rvecs and back.tvecs == cal.tvecs and back.board == cal.board


def test_calibration_is_frozen(real_result):
    cal = real_result.calibration
    with pytest.raises(AttributeError):
        cal.rms_px = 0.0
    with pytest.raises(ValueError):
        cal.camera_matrix[0, 0] = 1.0


@pytest.mark.parametrize("text, fragment", [
    ("{not json", "not valid JSON"),
    ("[1, 2]", "expected a JSON object"),
    ('{"format": "other", "version": 1}', "not a camera calibration"),
    ('{"format": "softtwin.camera-calibration", "version": 99}', "unsupported version"),
    ('{"format": "softtwin.camera-calibration", "version": 1, "image_size": [640, 480]}', "missing field"),
    ('{"format": "softtwin.camera-calibration", "version": 1, "image_size": [640, 480], '
     '"camera_matrix": [[1, 0], [0, 1]], "dist_coeffs": [0, 0, 0, 0, 0], "rms_px": 0.3}', "3x3"),
    ('{"format": "softtwin.camera-calibration", "version": 1, "image_size": [640, 480], '
     '"camera_matrix": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "dist_coeffs": "abc", "rms_px": 0.3}', "malformed"),
])
def test_malformed_calibration_json(tmp_path, text, fragment):
    p = tmp_path / "bad.json"
    p.write_text(text)
    with pytest.raises(CalibrationError, match=fragment) as e:
        CameraCalibration.load(p)
    assert "\n" not in str(e.value) and str(p) in str(e.value)


def test_missing_calibration_file(tmp_path):
    with pytest.raises(CalibrationError, match="no such file"):
        CameraCalibration.load(tmp_path / "absent.json")


def test_random_bytes_image(tmp_path):
    p = tmp_path / "noise.png"
    p.write_bytes(np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8).tobytes())
    with pytest.raises(CalibrationError, match="not a readable image"):
        load_image(p)
    empty = tmp_path / "empty.jpg"
    empty.write_bytes(b"")
    with pytest.raises(CalibrationError, match="not a readable image"):
        load_image(empty)


def test_image_without_board_is_not_found():
    rng = np.random.default_rng(0)
    blank = np.full((480, 640), 128, np.uint8)
    noisy = cv2.GaussianBlur(rng.integers(0, 256, (480, 640), dtype=np.uint8), (5, 5), 0)
    assert find_corners(blank, BOARD) is None
    assert find_corners(noisy, BOARD) is None


def test_no_corners_raises():
    with pytest.raises(CalibrationError, match="no usable images"):
        calibrate([], (640, 480), BOARD)
    with pytest.raises(CalibrationError, match="expected 48 corners"):
        calibrate([np.zeros((10, 2))], (640, 480), BOARD)


@pytest.mark.parametrize("text", ["8", "8x", "axb", "1x6", "8x6x2", ""])
def test_bad_board_spec(text):
    with pytest.raises(CalibrationError):
        BoardSpec.parse(text)


def test_board_spec_parse():
    assert BoardSpec.parse("8x6", 25) == BoardSpec(8, 6, 25.0)
    with pytest.raises(CalibrationError):
        BoardSpec.parse("8x6", -1)
