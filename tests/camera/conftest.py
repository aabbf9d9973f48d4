"""Fixtures for the camera tests: the 14 real calibration images and synthetic board views."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from softtwin.camera.calibration import BoardSpec, CameraCalibration, calibrate_images
from softtwin.sim.camera import CameraConfig, CameraRenderer

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "softgripper-2018"
CALIB_DIR = DATA / "camera-calibration"
BOARD = BoardSpec(8, 6, 30.0)


def real_images() -> list[Path]:
    if not CALIB_DIR.is_dir():
        pytest.skip(f"real calibration images not available: {CALIB_DIR} is absent")
    images = sorted(CALIB_DIR.glob("*.png"))
    if len(images) != 14:
        pytest.skip(f"expected 14 calibration images in {CALIB_DIR}, found {len(images)}")
    return images


@pytest.fixture(scope="session")
def real_result():
    return calibrate_images(real_images(), BOARD)


def sim_calibration(cfg: CameraConfig) -> CameraCalibration:
    """The virtual camera's exact model as a CameraCalibration."""
    return CameraCalibration(camera_matrix=cfg.camera_matrix(), dist_coeffs=cfg.dist_coeffs(),
                             image_size=(cfg.width, cfg.height), rms_px=0.0)


# board poses (board frame -> camera, OpenCV), the board's inner corners spanning 210 x 150 mm
SIM_POSES = [
    ((0.0, 0.0, 0.0), (-105.0, -75.0, 480.0)),
    ((0.35, 0.0, 0.05), (-105.0, -75.0, 470.0)),
    ((-0.35, 0.1, -0.05), (-105.0, -70.0, 480.0)),
    ((0.0, 0.4, 0.1), (-110.0, -75.0, 470.0)),
    ((0.05, -0.4, -0.1), (-100.0, -80.0, 470.0)),
    ((0.25, 0.3, 0.2), (-120.0, -60.0, 500.0)),
    ((-0.25, -0.3, -0.15), (-90.0, -90.0, 460.0)),
    ((0.2, -0.25, 1.2), (-20.0, -140.0, 470.0)),
]


def render_board(renderer: CameraRenderer, board: BoardSpec = BOARD, margin_squares: float = 0.8) -> np.ndarray:
    """Grey image of a finite checkerboard (board.cols+1 x board.rows+1 squares, white margin) on the
    plane z = 0 of the renderer's world frame, seen through its lens (anti-aliased like its background)."""
    cfg = renderer.config
    v, u = np.mgrid[0:cfg.height, 0:cfg.width].astype(np.float64)
    und = renderer.undistort_normalized(np.stack([u.ravel(), v.ravel()], axis=-1))
    rays = np.concatenate([und, np.ones((len(und), 1))], axis=1) @ renderer.R
    centre = -renderer.R.T @ renderer.t
    lam = -centre[2] / rays[:, 2]
    # square coordinates: inner corner (0, 0) of the board is at (0, 0) mm; squares start one before it
    hit = ((centre[:2] + lam[:, None] * rays[:, :2]) / board.square_mm + 1.0).reshape(cfg.height, cfg.width, 2)
    a = []
    for axis in range(2):
        x = hit[..., axis]
        gv, gu = np.gradient(x)
        per_px = np.maximum(np.hypot(gu, gv), 1e-9)
        dist_px = np.abs(x - np.rint(x)) / per_px
        sign = np.where(np.floor(x).astype(np.int64) % 2 == 0, 1.0, -1.0)
        a.append(sign * np.clip(2.0 * dist_px, 0.0, 1.0))
    dark = 0.5 + 0.5 * a[0] * a[1]
    n = (board.cols + 1, board.rows + 1)
    inside = np.ones_like(dark, dtype=bool)
    for axis in range(2):
        inside &= (hit[..., axis] >= 0) & (hit[..., axis] <= n[axis])
    dark = np.where(inside, dark, 0.0)
    on_card = np.ones_like(inside)
    for axis in range(2):
        on_card &= (hit[..., axis] >= -margin_squares) & (hit[..., axis] <= n[axis] + margin_squares)
    img = np.where(on_card, 225.0 - 190.0 * dark, 110.0)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def sim_renderer(rvec, tvec, **kw) -> CameraRenderer:
    return CameraRenderer(CameraConfig(rvec=tuple(rvec), tvec=tuple(tvec), noise_sigma=0.0, **kw))
