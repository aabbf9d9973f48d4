"""Undistortion and the board-plane homography: marker pixels <-> millimetres on a plane.

The board frame is OpenCV's: origin at the first detected inner corner, x along a row of
corners, y along a column, z = 0 on the board (z points away from the camera side the board
faces). A `PlaneMapping` is the homography of a plane z = `z_mm` of that frame; pixels are the
raw, distorted image pixels (u right, v down, pixel centres at integers), as in `softtwin.sim.camera`.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from softtwin.camera.calibration import BoardSpec, CalibrationError, CameraCalibration, find_corners

_UNDIST_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)


def _as_points(points) -> tuple[np.ndarray, tuple[int, ...]]:
    p = np.asarray(points, dtype=np.float64)
    if p.shape[-1] != 2:
        raise ValueError(f"points must have shape (..., 2), got {p.shape}")
    return p.reshape(-1, 2), p.shape[:-1]


def undistort_points(pixels, calibration: CameraCalibration, normalized: bool = False) -> np.ndarray:
    """Distorted pixels (..., 2) -> undistorted ideal pixels with the same camera matrix
    (or normalised image coordinates x/z, y/z if `normalized`)."""
    p, shape = _as_points(pixels)
    if len(p) == 0:
        return np.zeros(shape + (2,))
    k, d = calibration.camera_matrix, calibration.dist_coeffs
    out = cv2.undistortPoints(p.reshape(-1, 1, 2), k, d, None, None, None if normalized else k, _UNDIST_CRITERIA)
    return out.reshape(shape + (2,)).astype(np.float64)


def distort_points(normalized_xy, calibration: CameraCalibration) -> np.ndarray:
    """Normalised image coordinates (..., 2) -> distorted pixels (..., 2)."""
    p, shape = _as_points(normalized_xy)
    if len(p) == 0:
        return np.zeros(shape + (2,))
    pts = np.concatenate([p, np.ones((len(p), 1))], axis=1).reshape(-1, 1, 3)
    out, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), calibration.camera_matrix, calibration.dist_coeffs)
    return out.reshape(shape + (2,))


@dataclass(frozen=True)
class PlaneMapping:
    calibration: CameraCalibration
    homography: np.ndarray
    """3x3: plane (x_mm, y_mm, 1) -> normalised image coordinates (homogeneous)."""

    @classmethod
    def from_pose(cls, calibration: CameraCalibration, rvec, tvec, z_mm: float = 0.0) -> "PlaneMapping":
        """From the board pose (board -> camera, Rodrigues, mm) for the plane z = `z_mm` of the board frame."""
        r, _ = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3))
        t = np.asarray(tvec, dtype=np.float64).reshape(3)
        h = np.column_stack([r[:, 0], r[:, 1], r[:, 2] * float(z_mm) + t])
        if abs(np.linalg.det(h)) < 1e-12:
            raise CalibrationError("degenerate plane pose (the camera lies in the plane)")
        return cls(calibration=calibration, homography=h / h[2, 2] if abs(h[2, 2]) > 1e-12 else h)

    @classmethod
    def from_extrinsics(cls, calibration: CameraCalibration, index: int = 0, z_mm: float = 0.0) -> "PlaneMapping":
        """From the board pose the calibration estimated for its `index`-th image."""
        if not calibration.rvecs or not -len(calibration.rvecs) <= index < len(calibration.rvecs):
            raise CalibrationError(f"calibration has no extrinsics for image {index} "
                                   f"({len(calibration.rvecs)} stored)")
        return cls.from_pose(calibration, calibration.rvecs[index], calibration.tvecs[index], z_mm)

    @classmethod
    def from_corners(cls, corners, calibration: CameraCalibration, board: BoardSpec,
                     z_mm: float = 0.0) -> "PlaneMapping":
        """From detected board corners (cols*rows, 2) in one image (pose by solvePnP)."""
        c = np.asarray(corners, dtype=np.float64).reshape(-1, 1, 2)
        obj = board.object_points().astype(np.float64).reshape(-1, 1, 3)
        if len(c) != len(obj):
            raise CalibrationError(f"expected {len(obj)} corners, got {len(c)}")
        ok, rvec, tvec = cv2.solvePnP(obj, c, calibration.camera_matrix, calibration.dist_coeffs,
                                      flags=cv2.SOLVEPNP_ITERATIVE)
        if not ok:
            raise CalibrationError("could not estimate the board pose from its corners")
        return cls.from_pose(calibration, rvec, tvec, z_mm)

    @classmethod
    def from_image(cls, image: np.ndarray, calibration: CameraCalibration, board: BoardSpec,
                   z_mm: float = 0.0) -> "PlaneMapping":
        """From one image of the board (the board must be found in it)."""
        corners = find_corners(image, board)
        if corners is None:
            raise CalibrationError(f"the {board.cols}x{board.rows} board was not found in the image")
        return cls.from_corners(corners, calibration, board, z_mm)

    def pixels_to_mm(self, pixels) -> np.ndarray:
        """Distorted image pixels (..., 2) -> (x, y) mm on the plane (..., 2)."""
        p, shape = _as_points(pixels)
        n = undistort_points(p, self.calibration, normalized=True)
        hom = np.concatenate([n, np.ones((len(n), 1))], axis=1) @ np.linalg.inv(self.homography).T
        return (hom[:, :2] / hom[:, 2:3]).reshape(shape + (2,))

    def mm_to_pixels(self, points_mm) -> np.ndarray:
        """(x, y) mm on the plane (..., 2) -> distorted image pixels (..., 2)."""
        p, shape = _as_points(points_mm)
        hom = np.concatenate([p, np.ones((len(p), 1))], axis=1) @ self.homography.T
        return distort_points(hom[:, :2] / hom[:, 2:3], self.calibration).reshape(shape + (2,))

    def pixel_homography(self) -> np.ndarray:
        """3x3: plane mm -> undistorted ideal pixels (for cv2.warpPerspective of undistorted images)."""
        return self.calibration.camera_matrix @ self.homography
