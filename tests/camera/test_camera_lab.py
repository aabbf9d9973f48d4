"""A camera model obtained as a lab would (rendered boards, blur, noise, JPEG; calibrate, then the plane board)."""

import numpy as np
import pytest

from softtwin.camera.lab import LabConfig, footage_errors, lab_model
from softtwin.profiles import load_profile
from softtwin.sim.camera import CameraConfig


@pytest.fixture(scope="module")
def profile():
    return load_profile("bellows-finger")


def test_lab_model_reads_markers_close_to_the_truth(tmp_path, profile):
    model, result = lab_model(tmp_path, LabConfig(views=6))
    cal, truth = result.calibration, CameraConfig()
    assert not result.not_found and 0 < cal.rms_px < 0.5
    assert abs(cal.camera_matrix[0, 0] - truth.fx) < 3.0 and abs(cal.camera_matrix[0, 2] - truth.cx) < 3.0
    markers = np.array([[[30.0, 2.0], [60.0, 20.0], [80.0, 45.0]], [[32.0, 0.0], [66.0, 0.0], [100.0, 0.0]]])
    err = footage_errors(model, markers)
    assert 0 < err.max() < 0.1          # the lab's model adds a few micrometres; the exact one adds none
    assert sorted(p.name for p in tmp_path.iterdir())[-1] == "plane.png"
