
import cv2
import numpy as np
import pytest

from softtwin.sim.actuator import VirtualActuator
from softtwin.sim.camera import CameraConfig, CameraRenderer, FrameClock, encode_jpeg


@pytest.fixture(scope="module")
def cam():
    return CameraRenderer(seed=0)


@pytest.fixture(scope="module")
def samples(profile):
    a = VirtualActuator(profile, seed=0)
    out = []
    for p in (0.0, 45.0, 90.0):
        for _ in range(150):
            s = a.step(0.01, p)
        out.append(s)
    return out


def _red_mask(img):
    b, g, r = (img[..., i].astype(np.int32) for i in range(3))
    return np.clip((r - np.maximum(g, b)) / (215.0 - 45.0), 0.0, 1.0)


def test_markers_are_where_the_camera_says(cam, samples):
    for s in samples:
        f = cam.render_sample(s)
        assert f.image.shape == (480, 640, 3) and f.image.dtype == np.uint8
        red = _red_mask(f.image)
        for u, v in f.markers_px:
            assert 10 < u < 630 and 10 < v < 470
            iu, iv = int(round(u)), int(round(v))
            assert red[iv, iu] > 0.9                                  # red at the centre
            win = red[iv - 12:iv + 13, iu - 12:iu + 13]
            vv, uu = np.mgrid[iv - 12:iv + 13, iu - 12:iu + 13]
            w = np.where(win > 0.05, win, 0)
            cu, cv_ = (w * uu).sum() / w.sum(), (w * vv).sum() / w.sum()
            assert np.hypot(cu - u, cv_ - v) < 0.25                   # sub-pixel ground truth
        radius_px = cam.config.marker_radius_mm * cam.config.fx / cam.config.distance_mm
        assert (red > 0.5).sum() == pytest.approx(len(f.markers_px) * np.pi * radius_px ** 2, rel=0.2)


def test_projection_matches_opencv(cam, samples):
    r, t = cam.config.pose()
    rvec, _ = cv2.Rodrigues(r)
    pts = np.c_[samples[2].layer_mm, np.zeros(len(samples[2].layer_mm))]
    ref, _ = cv2.projectPoints(pts, rvec, t, cam.config.camera_matrix(), cam.config.dist_coeffs())
    np.testing.assert_allclose(cam.project(samples[2].layer_mm), ref.reshape(-1, 2), atol=1e-9)
    und = cam.undistort_normalized(ref.reshape(-1, 2))
    c = pts @ r.T + t
    np.testing.assert_allclose(und, c[:, :2] / c[:, 2:], atol=1e-9)


def test_unproject_inverts_project(cam, samples):
    m = samples[2].markers_mm
    np.testing.assert_allclose(cam.unproject_to_plane(cam.project(m)), m, atol=1e-6)


def test_background_is_a_checkerboard(cam):
    cfg = cam.config
    g = cv2.cvtColor(cam.background, cv2.COLOR_BGR2GRAY)
    assert (g < 80).mean() > 0.3 and (g > 150).mean() > 0.3
    checked = 0
    for i in range(-3, 8):
        for j in range(-3, 6):
            centre = np.array([cfg.board_origin_mm[0] + (i + 0.5) * cfg.square_mm,
                               cfg.board_origin_mm[1] + (j + 0.5) * cfg.square_mm, -cfg.board_offset_mm])
            u, v = cam.project(centre)
            if 5 < u < cfg.width - 5 and 5 < v < cfg.height - 5:
                dark = (i + j) % 2 == 1
                assert (g[int(round(v)), int(round(u))] < 80) == dark
                checked += 1
    assert checked > 20


def test_strip_is_dark(cam, samples):
    s = samples[1]
    f = cam.render_sample(s)
    g = cv2.cvtColor(f.image, cv2.COLOR_BGR2GRAY)
    mid = 0.5 * (s.layer_mm[10] + s.layer_mm[11])
    d = s.layer_mm[11] - s.layer_mm[10]
    inside = mid + 4.0 * np.array([d[1], -d[0]]) / np.linalg.norm(d)    # 4 mm into the strip
    u, v = cam.project(inside)
    assert g[int(round(v)), int(round(u))] < 70


def test_jpeg_round_trip(cam, samples):
    """The render rate is a benchmark figure, not asserted here (a shared machine is noisy)."""
    f = cam.render_sample(samples[0])
    jpg = encode_jpeg(f.image, 85)
    assert jpg[:2] == b"\xff\xd8"
    back = cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_COLOR)
    assert back.shape == f.image.shape
    assert np.abs(back.astype(int) - f.image.astype(int)).mean() < 6
    with pytest.raises(ValueError):
        encode_jpeg(f.image, 0)


def test_deterministic_frames(samples):
    a = CameraRenderer(seed=4).render_sample(samples[1]).image
    b = CameraRenderer(seed=4).render_sample(samples[1]).image
    np.testing.assert_array_equal(a, b)
    clean = CameraRenderer(CameraConfig(noise_sigma=0.0)).render_sample(samples[1]).image
    assert np.abs(clean.astype(int) - a.astype(int)).mean() > 0.5


def test_frame_clock():
    c = FrameClock(30.0)
    t = np.arange(0, 1_000_000_000, 10_000_000)           # 100 Hz sensor time line, 1 s
    due = [int(x) for x in t if c.due(int(x))]
    assert len(due) == 30
    with pytest.raises(ValueError):
        FrameClock(0)
