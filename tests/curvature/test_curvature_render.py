"""The flex finger's virtual camera: geometry of the arc, determinism, validation."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from softtwin.curvature.render import (
    HD_CAMERA,
    FlexCamera,
    FlexCameraConfig,
    camera_config_for_profile,
    finger_outline_mm,
    neutral_axis_mm,
)
from softtwin.profiles.profile import load_profile


def test_neutral_axis_is_a_constant_curvature_arc_of_the_given_length():
    k, length = 1 / 40.0, 100.0
    c = neutral_axis_mm(k, length, 2000, start_mm=10.0)
    assert np.allclose(c[0], [10.0, 0.0])
    assert np.sum(np.linalg.norm(np.diff(c, axis=0), axis=1)) == pytest.approx(length, rel=1e-5)
    assert np.allclose(np.hypot(c[:, 0] - 10.0, c[:, 1] - 40.0), 40.0)
    straight = neutral_axis_mm(0.0, length, 11)
    assert np.allclose(straight[:, 1], 0.0) and straight[-1, 0] == pytest.approx(length)
    # the body lies outside the layer (away from the bend): radii 40 to 56 for a 16 mm finger
    outline = finger_outline_mm(k, length, 16.0, 50)
    r = np.hypot(outline[:, 0], outline[:, 1] - 40.0)
    assert np.allclose(np.sort(np.unique(np.round(r, 6))), [40.0, 56.0])


def test_frame_shows_the_finger_where_the_camera_projects_it():
    cam = FlexCamera(seed=2)
    assert cam.image_size == (1280, 720)
    img = cam.render(1 / 60.0, 100.0)
    assert img.shape == (720, 1280, 3) and img.dtype == np.uint8
    dark = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) < 110
    start = cam.config.arc_start_mm
    on = cam.project(finger_outline_mm(1 / 60.0, 100.0, 0.0, 50, start, offset_mm=8.0)[2:48])   # the mid-line
    assert all(dark[int(round(v)), int(round(u))] for u, v in on)
    off = cam.project(finger_outline_mm(1 / 60.0, 100.0, 56.0, 50, start, offset_mm=-20.0))   # 20 mm beyond either side
    assert not any(dark[int(round(v)), int(round(u))] for u, v in off if 0 <= u < 1280 and 0 <= v < 720)
    assert not (cv2.cvtColor(cam.render_empty(), cv2.COLOR_BGR2GRAY) < 110).any()
    # the camera model is the exact sim model of the configured camera
    p = np.array([[30.0, 20.0, 0.0]])
    from softtwin.camera.model import CameraModel

    assert np.allclose(cam.camera_model.base_mm_to_pixels(p), CameraModel.for_sim(HD_CAMERA).base_mm_to_pixels(p))


def test_same_seed_same_frames_and_noise_present():
    a, b = FlexCamera(seed=5), FlexCamera(seed=5)
    assert np.array_equal(a.render(0.01, 90.0), b.render(0.01, 90.0))
    quiet = FlexCamera(FlexCameraConfig(noise_sigma=0.0), seed=5)
    assert not np.array_equal(quiet.render(0.01, 90.0), a.render(0.01, 90.0))


def test_bad_arguments_and_configs():
    cam = FlexCamera()
    for args in ((float("nan"), 100.0), (0.01, 0.0), (0.01, -5.0), (0.01, float("inf"))):
        with pytest.raises(ValueError):
            cam.render(*args)
    with pytest.raises(ValueError):
        cam.render(0.01, 100.0, thickness_mm=0.0)
    for bad in ({"thickness_mm": 0}, {"arc_start_mm": -1.0}, {"finger_bgr": (0, 0, 300)}, {"shadow_strength": 1.0},
                {"shadow_blur_px": 4},
                {"vignette": -0.1}, {"noise_sigma": -1}, {"arc_samples": 3}, {"clamp_mm": (-1.0, 2.0)}):
        with pytest.raises(ValueError):
            FlexCameraConfig(**bad)
    with pytest.raises(TypeError):
        FlexCameraConfig(camera="hd")


def test_config_from_the_flex_finger_profile():
    cfg = camera_config_for_profile(load_profile("flex-finger"))
    assert (cfg.thickness_mm, cfg.arc_start_mm) == (16.0, 10.0)
