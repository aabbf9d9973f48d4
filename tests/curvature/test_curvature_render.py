"""The flex finger's virtual camera: geometry of the arc, determinism, validation."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from softtwin.curvature.render import HD_CAMERA, FlexCamera, FlexCameraConfig, centre_line_mm, finger_outline_mm


def test_centre_line_is_a_constant_curvature_arc_of_the_given_length():
    k, length = 1 / 40.0, 100.0
    c = centre_line_mm(k, length, 2000)
    assert np.allclose(c[0], 0.0)
    assert np.sum(np.linalg.norm(np.diff(c, axis=0), axis=1)) == pytest.approx(length, rel=1e-5)
    assert np.allclose(np.hypot(c[:, 0], c[:, 1] - 40.0), 40.0)
    straight = centre_line_mm(0.0, length, 11)
    assert np.allclose(straight[:, 1], 0.0) and straight[-1, 0] == pytest.approx(length)
    outline = finger_outline_mm(k, length, 10.0, 50)
    r = np.hypot(outline[:, 0], outline[:, 1] - 40.0)
    assert np.allclose(np.sort(np.unique(np.round(r, 6))), [35.0, 45.0])


def test_frame_shows_the_finger_where_the_camera_projects_it():
    cam = FlexCamera(seed=2)
    assert cam.image_size == (1280, 720)
    img = cam.render(1 / 60.0, 100.0)
    assert img.shape == (720, 1280, 3) and img.dtype == np.uint8
    dark = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) < 110
    on = cam.project(centre_line_mm(1 / 60.0, 100.0, 50)[2:-2])
    assert all(dark[int(round(v)), int(round(u))] for u, v in on)
    off = cam.project(finger_outline_mm(1 / 60.0, 100.0, 40.0, 50))     # 20 mm either side of the centre line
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
        cam.render(0.01, 100.0, width_mm=0.0)
    for bad in ({"width_mm": 0}, {"finger_bgr": (0, 0, 300)}, {"shadow_strength": 1.0}, {"shadow_blur_px": 4},
                {"vignette": -0.1}, {"noise_sigma": -1}, {"arc_samples": 3}, {"clamp_mm": (-1.0, 2.0)}):
        with pytest.raises(ValueError):
            FlexCameraConfig(**bad)
    with pytest.raises(TypeError):
        FlexCameraConfig(camera="hd")
