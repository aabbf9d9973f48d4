"""Radius extraction on rendered arcs of known radius, straight fingers and degenerate frames."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from softtwin.curvature.extract import ExtractConfig, RadiusExtractor, decode_jpeg
from softtwin.curvature.fit import DEGENERATE, NO_FIT, OK, STRAIGHT, FitConfig, fit_circle
from softtwin.curvature.render import FlexCamera
from softtwin.sim.camera import encode_jpeg

LENGTH_MM = 100.0
WORKING_RADII_MM = (33.0, 40.0, 60.0, 100.0, 150.0, 200.0, 250.0)
"""Working range of the 100 mm flex finger (layer radius): bending angles from 0.4 rad (250 mm) to 3 rad (33 mm)."""


@pytest.fixture(scope="module")
def cam() -> FlexCamera:
    return FlexCamera(seed=7)


@pytest.fixture(scope="module")
def extractor(cam) -> RadiusExtractor:
    return RadiusExtractor(cam.camera_model)


@pytest.mark.parametrize("radius_mm", WORKING_RADII_MM)
def test_rendered_arc_radius_within_2_percent(cam, extractor, radius_mm):
    r = extractor.extract(decode_jpeg(encode_jpeg(cam.render(1.0 / radius_mm, LENGTH_MM), 90)))
    assert r.status == OK, r.reason
    assert abs(r.radius_mm - radius_mm) / radius_mm < 0.02
    assert r.curvature_per_mm == pytest.approx(1.0 / r.radius_mm)
    assert r.residual_mm < 0.3 and r.point_count > 100
    # the centre seen in the image is where the camera projects the true centre (arc start, R)
    true_px = cam.camera_model.base_mm_to_pixels(np.array([[cam.config.arc_start_mm, radius_mm, 0.0]]))[0]
    assert np.hypot(*(np.asarray(r.centre_px) - true_px)) < 0.03 * radius_mm / extractor._mm_per_px


def test_bending_the_other_way_gives_a_negative_curvature():
    """The finger bends toward +y; a camera aimed at the -y side sees it bend the other way."""
    from dataclasses import replace

    from softtwin.curvature.render import HD_CAMERA, FlexCameraConfig

    cam = FlexCamera(FlexCameraConfig(camera=replace(HD_CAMERA, target_mm=(55.0, -30.0, 0.0))), seed=7)
    r = RadiusExtractor(cam.camera_model).extract(cam.render(-1.0 / 80.0, LENGTH_MM))
    assert r.status == OK
    assert r.curvature_per_mm < 0 and abs(r.radius_mm - 80.0) < 1.6


@pytest.mark.parametrize("thickness_mm,length_mm", [(8.0, 100.0), (24.0, 100.0), (16.0, 70.0)])
def test_other_finger_sizes(cam, thickness_mm, length_mm):
    ex = RadiusExtractor(cam.camera_model, ExtractConfig(layer_offset_mm=thickness_mm / 2))
    r = ex.extract(cam.render(1.0 / 60.0, length_mm, thickness_mm))
    assert r.status == OK, r.reason
    assert abs(r.radius_mm - 60.0) < 1.2


def test_layer_offset_is_half_the_profile_thickness_and_zero_gives_the_mid_line(cam):
    from softtwin.profiles.profile import load_profile

    assert ExtractConfig.for_profile(load_profile("flex-finger")).layer_offset_mm == 8.0
    r = RadiusExtractor(cam.camera_model, ExtractConfig(layer_offset_mm=0.0)).extract(cam.render(1 / 50.0, LENGTH_MM))
    assert r.status == OK and abs(r.radius_mm - 58.0) < 1.0


def test_the_original_pipeline_variant_agrees(cam):
    """Undistorting the frame first and the original's square 31x31 erosion (scaled to 1280 px)."""
    ex = RadiusExtractor(cam.camera_model, ExtractConfig.scaled_original(1280, undistort="image"))
    assert ex.config.erode_px == 31
    for radius_mm in (40.0, 120.0):
        r = ex.extract(cam.render(1.0 / radius_mm, LENGTH_MM))
        assert r.status == OK, r.reason
        assert abs(r.radius_mm - radius_mm) / radius_mm < 0.02


@pytest.mark.parametrize("curvature_per_mm", [0.0, 1e-5, -1e-5])
def test_straight_finger_is_straight_not_a_number(cam, extractor, curvature_per_mm):
    r = extractor.extract(cam.render(curvature_per_mm, LENGTH_MM))
    assert r.status == STRAIGHT, (r.status_name, r.radius_mm, r.reason)
    assert r.radius_mm == 0.0 and r.curvature_per_mm == 0.0


def _degenerate_frames(cam: FlexCamera) -> dict[str, np.ndarray]:
    w, h = cam.image_size
    rng = np.random.default_rng(1)
    blob = cam.render_empty()
    cv2.circle(blob, (600, 360), 80, (40, 40, 40), -1)
    square = cam.render_empty()
    cv2.rectangle(square, (500, 200), (700, 400), (40, 40, 40), -1)
    half = cam.render_empty()
    half[:, : w * 3 // 5] = 30
    speck = cam.render_empty()
    cv2.circle(speck, (300, 300), 6, (20, 20, 20), -1)
    return {"blank white": np.full((h, w, 3), 230, np.uint8), "blank black": np.zeros((h, w, 3), np.uint8),
            "uniform noise": rng.integers(0, 256, (h, w, 3), dtype=np.uint8),
            "gaussian noise": np.clip(rng.normal(128, 60, (h, w, 3)), 0, 255).astype(np.uint8),
            "no actuator": cam.render_empty(), "blob": blob, "square": square, "half dark": half, "speck": speck}


def test_degenerate_frames_are_degenerate_never_a_number(cam, extractor):
    for name, img in _degenerate_frames(cam).items():
        r = extractor.extract(img)
        assert r.status == DEGENERATE, (name, r.status_name, r.radius_mm)
        assert r.radius_mm == 0.0 and r.curvature_per_mm == 0.0, name
        assert r.reason, name


def test_elongated_shapes_that_are_not_arcs_do_not_fit(cam, extractor):
    s_curve = cam.render_empty()
    x = np.linspace(200, 1000, 200)
    cv2.polylines(s_curve, [np.stack([x, 360 + 120 * np.sin((x - 200) / 800 * 2 * np.pi)], 1).astype(np.int32)],
                  False, (40, 40, 40), 60)
    vee = cam.render_empty()
    cv2.polylines(vee, [np.array([[200, 200], [600, 600], [1000, 200]], np.int32)], False, (40, 40, 40), 60)
    for name, img in (("S curve", s_curve), ("V", vee)):
        r = extractor.extract(img)
        assert r.status == NO_FIT, (name, r.status_name, r.reason)
        assert r.radius_mm == 0.0 and r.residual_mm > 1.0


def test_bad_inputs(cam, extractor):
    assert extractor.extract(None).status == DEGENERATE
    assert extractor.extract(np.zeros((0, 0, 3), np.uint8)).status == DEGENERATE
    small = cv2.resize(cam.render(1 / 50, LENGTH_MM), (640, 360))
    r = extractor.extract(small)
    assert r.status == DEGENERATE and "640x360" in r.reason
    r = extractor.extract(cam.render(1 / 50, LENGTH_MM).astype(np.float32))
    assert r.status == DEGENERATE and "float32" in r.reason
    for data in (b"", b"\xff\xd8\xff\xe0garbage", b"not an image at all", encode_jpeg(cam.render(1 / 50, 100))[:400]):
        img = decode_jpeg(data)
        assert img is None or extractor.extract(img).status != OK


def test_grey_frames_are_accepted(cam, extractor):
    grey = cv2.cvtColor(cam.render(1 / 70, LENGTH_MM), cv2.COLOR_BGR2GRAY)
    r = extractor.extract(grey)
    assert r.status == OK and abs(r.radius_mm - 70) < 1.4


def test_fit_on_exact_points():
    t = np.linspace(0.3, 2.0, 300)
    pts = np.stack([10 + 50 * np.cos(t), -4 + 50 * np.sin(t)], axis=1)
    f = fit_circle(pts)
    assert f.status == OK and f.radius_mm == pytest.approx(50.0, rel=1e-9)
    assert f.centre_mm == pytest.approx((10.0, -4.0), abs=1e-7)
    line = np.stack([np.linspace(0, 100, 300), 0.05 * np.sin(np.linspace(0, 30, 300))], axis=1)
    assert fit_circle(line).status == STRAIGHT
    assert fit_circle(pts[:5]).status == DEGENERATE
    assert fit_circle(np.full((50, 2), np.nan)).status == DEGENERATE
    rng = np.random.default_rng(0)
    assert fit_circle(rng.normal(0, 20, (300, 2))).status == NO_FIT


def test_configs_are_validated():
    for bad in ({"undistort": "both"}, {"finger": "grey"}, {"roi_px": (0, 0, 4, 100)},
                {"roi_px": (-1, 0, 100, 100)}, {"roi_px": (0, 0, 100)}, {"roi_px": (0.5, 0, 100, 100)},
                {"blur_px": 4}, {"threshold": 300}, {"erode_px": 0}, {"erode_fraction": 1.0},
                {"layer_offset_mm": -1.0}, {"min_area_fraction": 0.6}, {"min_elongation": 0}, {"fit": 3}):
        with pytest.raises((ValueError, TypeError)):
            ExtractConfig(**bad)
    for bad in ({"straight_sagitta_mm": 0}, {"max_residual_mm": -1}, {"min_points": 2}, {"refits": -1}):
        with pytest.raises(ValueError):
            FitConfig(**bad)
    with pytest.raises(TypeError):
        RadiusExtractor("not a model")


def test_nearly_straight_skeleton_where_lm_from_the_mean_does_not_converge(monkeypatch):
    """Skeleton points of a real session frame (curvature 2.8e-4 1/mm): after the robust trim the
    start at the points' mean is too far from the distant centre for LM; the algebraic restart
    finds the circle, whose sagitta says straight."""
    from pathlib import Path

    import softtwin.curvature.fit as fit_module

    pts = np.loadtxt(Path(__file__).parents[1] / "data" / "curvature" / "near_straight_skeleton_mm.csv", delimiter=",")
    f = fit_circle(pts)
    assert f.status == STRAIGHT and "sagitta" in f.reason
    f = fit_circle(pts, FitConfig(straight_sagitta_mm=0.1))
    assert f.status == OK and 1.0 / f.radius_mm == pytest.approx(2.83e-4, abs=0.6e-4)
    monkeypatch.setattr(fit_module, "kasa_start", lambda points: None)
    f = fit_circle(pts)
    assert f.status == NO_FIT and "no convergence" in f.reason


def test_a_light_finger_on_a_dark_background():
    from softtwin.curvature.render import FlexCameraConfig

    cam = FlexCamera(FlexCameraConfig(background_bgr=(40, 38, 36), finger_bgr=(215, 220, 225), clamp_bgr=(70, 70, 70),
                                      shadow_strength=0.0), seed=2)
    img = cam.render(1 / 75.0, LENGTH_MM)
    r = RadiusExtractor(cam.camera_model, ExtractConfig(finger="light")).extract(img)
    assert r.status == OK and abs(r.radius_mm - 75.0) < 1.5
    assert RadiusExtractor(cam.camera_model).extract(img).status != OK     # the dark-finger default sees the background


def test_a_region_of_interest_leaves_a_dark_clamp_out(cam):
    """A real rig's clamp may be as dark as the finger: it joins the silhouette and spoils the fit,
    unless the search is limited to the region the finger moves in."""
    from softtwin.curvature.render import FlexCameraConfig

    dark = FlexCamera(FlexCameraConfig(clamp_bgr=(45, 45, 45), clamp_mm=(40.0, 60.0)), seed=3)
    img = dark.render(1 / 90.0, LENGTH_MM)
    assert RadiusExtractor(dark.camera_model).extract(img).status == DEGENERATE     # finger + clamp: a blob
    x0 = int(np.ceil(dark.project(np.array([[dark.config.arc_start_mm + 2.0, 0.0]]))[0, 0]))
    roi = ExtractConfig(roi_px=(x0, 0, 1280 - x0, 720))
    r = RadiusExtractor(dark.camera_model, roi).extract(img)
    assert r.status == OK and abs(r.radius_mm - 90.0) < 1.8
    assert r.skeleton_px[:, 0].min() >= x0
    assert RadiusExtractor(dark.camera_model,
                           ExtractConfig(roi_px=(1200, 0, 200, 720))).extract(img).status == DEGENERATE
