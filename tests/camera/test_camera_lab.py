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


def test_the_cli_chain_a_lab_runs_gives_the_same_model(tmp_path, profile):
    """`camera virtual-views`, then the two commands it prints: `camera calibrate` and `camera model --face-up`."""
    import shlex

    from softtwin.camera.model import CameraModel
    from st_helpers import run_softtwin

    views = run_softtwin("camera", "virtual-views", str(tmp_path), "--views", "6")
    assert views.returncode == 0, views.stderr
    steps = [shlex.split(line.strip())[1:] for line in views.stdout.splitlines() if line.startswith("  softtwin ")]
    assert [s[:2] for s in steps] == [["camera", "calibrate"], ["camera", "model"]] and "--face-up" in steps[1]
    boards = sorted(str(p) for p in tmp_path.glob("board_*.png"))
    calibrate = [a for a in steps[0] if "*" not in a]
    calibrate[2:2] = boards
    for step in (calibrate, steps[1]):
        r = run_softtwin(*step)
        assert r.returncode == 0, r.stderr
    markers = np.array([[[30.0, 2.0], [60.0, 20.0], [80.0, 45.0]], [[32.0, 0.0], [66.0, 0.0], [100.0, 0.0]]])
    assert footage_errors(CameraModel.load(tmp_path / "camera-model.json"), markers).max() < 0.1
    wrong = [a for a in steps[1] if a != "--face-up"]
    wrong[wrong.index("-o") + 1] = str(tmp_path / "upside-down.json")
    assert run_softtwin(*wrong).returncode == 0
    assert footage_errors(CameraModel.load(tmp_path / "upside-down.json"), markers).max() > 10.0


def test_virtual_views_refuses_too_few_views(tmp_path):
    from st_helpers import run_softtwin

    r = run_softtwin("camera", "virtual-views", str(tmp_path), "--views", "2")
    assert r.returncode != 0 and "--views must be at least 3" in r.stderr
