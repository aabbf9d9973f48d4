"""Fixtures for the camera tests: the 14 real calibration images and synthetic board views."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from softtwin.camera import lab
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
    """The product's rendered checkerboard (`softtwin.camera.lab.render_board`), this folder's board by default."""
    return lab.render_board(renderer, board, margin_squares)


def sim_renderer(rvec, tvec, **kw) -> CameraRenderer:
    return CameraRenderer(CameraConfig(rvec=tuple(rvec), tvec=tuple(tvec), noise_sigma=0.0, **kw))
