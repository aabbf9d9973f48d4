"""Camera calibration (OpenCV) and board-plane pixel <-> millimetre conversion."""

from softtwin.camera.calibration import (
    BoardSpec,
    CalibrationError,
    CameraCalibration,
    calibrate,
    calibrate_images,
    find_corners,
    load_image,
)
from softtwin.camera.plane import PlaneMapping, undistort_points

__all__ = ["BoardSpec", "CalibrationError", "CameraCalibration", "PlaneMapping", "calibrate",
           "calibrate_images", "find_corners", "load_image", "undistort_points"]
