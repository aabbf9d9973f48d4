"""Undistortion and the board-plane homography: pixels <-> mm."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from conftest import BOARD, real_images, render_board, sim_calibration, sim_renderer
from softtwin.camera.calibration import CalibrationError, find_corners, load_image
from softtwin.camera.plane import PlaneMapping, distort_points, undistort_points
from softtwin.sim.camera import CameraConfig, CameraRenderer


def test_undistort_matches_virtual_camera():
    ren = CameraRenderer(CameraConfig(noise_sigma=0.0))
    cal = sim_calibration(ren.config)
    rng = np.random.default_rng(0)
    px = rng.uniform([0, 0], [640, 480], (200, 2))
    np.testing.assert_allclose(undistort_points(px, cal, normalized=True), ren.undistort_normalized(px), atol=1e-7)
    # back through the lens
    np.testing.assert_allclose(distort_points(undistort_points(px, cal, normalized=True), cal), px, atol=1e-5)
    ideal = undistort_points(px, cal)
    k = cal.camera_matrix
    np.testing.assert_allclose((ideal - k[:2, 2]) / [k[0, 0], k[1, 1]], ren.undistort_normalized(px), atol=1e-7)
    assert undistort_points(np.zeros((0, 2)), cal).shape == (0, 2)


def test_plane_mapping_matches_virtual_camera_on_bending_plane():
    """From the virtual camera's pose, pixels -> mm is its own unproject_to_plane, and back is project."""
    ren = CameraRenderer(CameraConfig(noise_sigma=0.0))
    cal = sim_calibration(ren.config)
    rvec, _ = cv2.Rodrigues(ren.R)
    plane = PlaneMapping.from_pose(cal, rvec, ren.t)
    pts_mm = np.random.default_rng(1).uniform([-20, -20], [120, 80], (100, 2))
    px = ren.project(pts_mm)
    np.testing.assert_allclose(plane.mm_to_pixels(pts_mm), px, atol=1e-6)
    np.testing.assert_allclose(plane.pixels_to_mm(px), pts_mm, atol=1e-5)
    np.testing.assert_allclose(plane.pixels_to_mm(px), ren.unproject_to_plane(px), atol=1e-5)
    # the board behind the bending plane: z = -board_offset_mm
    behind = PlaneMapping.from_pose(cal, rvec, ren.t, z_mm=-ren.config.board_offset_mm)
    p3 = np.concatenate([pts_mm, np.full((len(pts_mm), 1), -ren.config.board_offset_mm)], axis=1)
    np.testing.assert_allclose(behind.mm_to_pixels(pts_mm), ren.project(p3), atol=1e-6)


def test_plane_from_rendered_board_image():
    rvec, tvec = (0.25, 0.3, 0.2), (-120.0, -60.0, 500.0)
    ren = sim_renderer(rvec, tvec)
    cal = sim_calibration(ren.config)
    plane = PlaneMapping.from_image(render_board(ren), cal, BOARD)
    pts_mm = np.random.default_rng(2).uniform([0, 0], [210, 150], (50, 2))
    px = ren.project(pts_mm)
    np.testing.assert_allclose(plane.pixels_to_mm(px), pts_mm, atol=0.3)     # mm, from one image
    np.testing.assert_allclose(plane.mm_to_pixels(pts_mm), px, atol=0.3)     # px


def test_pixel_mm_pixel_round_trip_on_real_image(real_result):
    cal = real_result.calibration
    image = load_image(real_images()[0])
    corners = find_corners(image, BOARD)
    plane = PlaneMapping.from_image(image, cal, BOARD)
    mm = plane.pixels_to_mm(corners)
    grid = BOARD.object_points()[:, :2]
    # the detected corners land on the 30 mm grid
    assert np.sqrt(np.mean(np.sum((mm - grid) ** 2, axis=1))) < 0.5
    np.testing.assert_allclose(plane.mm_to_pixels(mm), corners, atol=1e-4)
    rng = np.random.default_rng(3)
    px = rng.uniform([50, 50], [590, 430], (100, 2))
    np.testing.assert_allclose(plane.mm_to_pixels(plane.pixels_to_mm(px)), px, atol=1e-4)
    # shapes are kept
    assert plane.pixels_to_mm(px.reshape(10, 10, 2)).shape == (10, 10, 2)
    # the calibration's own extrinsics of that image give nearly the same plane
    ext = PlaneMapping.from_extrinsics(cal, 0)
    np.testing.assert_allclose(ext.pixels_to_mm(corners), mm, atol=1.0)


def test_plane_errors(real_result):
    cal = real_result.calibration
    with pytest.raises(CalibrationError, match="board was not found"):
        PlaneMapping.from_image(np.full((480, 640), 200, np.uint8), cal, BOARD)
    with pytest.raises(CalibrationError, match="no extrinsics"):
        PlaneMapping.from_extrinsics(cal, 99)
    with pytest.raises(ValueError):
        PlaneMapping.from_extrinsics(cal, 0).pixels_to_mm(np.zeros((4, 3)))
