"""Alignment: interpolation at truth stamps and the video offset from motion (synthetic, known answers)."""

from __future__ import annotations

import numpy as np
import pytest

from softtwin.compare.align import estimate_offset, interpolate_at, motion_signal
from softtwin.profiles import load_profile
from softtwin.sim.actuator import VirtualActuator
from softtwin.sim.camera import CameraRenderer


def test_interpolate_exact_stamps_give_the_samples():
    t = np.array([0, 10, 20, 30], dtype=np.int64)
    v = np.arange(8, dtype=float).reshape(4, 2)
    out = interpolate_at(t, v, np.array([10, 30]), max_gap_ns=5)
    np.testing.assert_array_equal(out, v[[1, 3]])


def test_interpolate_between_neighbours_and_refuse_gaps():
    t = np.array([0, 10, 100], dtype=np.int64)
    v = np.array([[0.0], [10.0], [100.0]])
    out = interpolate_at(t, v, np.array([5, 50, -3, 104, 200]), max_gap_ns=5)
    assert out[0, 0] == pytest.approx(5.0)
    assert np.isnan(out[1, 0])          # 90 ns between neighbours > 2 * gap
    assert out[2, 0] == 0.0 and out[3, 0] == 100.0   # just outside, within the gap: nearest
    assert np.isnan(out[4, 0])


def test_interpolate_empty_inputs():
    assert interpolate_at(np.zeros(0, dtype=np.int64), np.zeros((0, 3)), np.array([1]), 5).shape == (1, 3)
    assert interpolate_at(np.array([1]), np.zeros((1, 3)), np.zeros(0, dtype=np.int64), 5).shape == (0, 3)


def _virtual_run(seconds: float, rate_hz: float = 100.0, seed: int = 3):
    profile = load_profile("bellows-finger")
    sim = VirtualActuator(profile, seed=seed)
    dt = 1.0 / rate_hz
    t_s, markers = [], []
    for i in range(int(seconds * rate_hz)):
        s = sim.step_auto(dt, t_ns=int(i * dt * 1e9))
        t_s.append(i * dt)
        markers.append(np.asarray(s.markers_mm, dtype=float))
    return np.array(t_s), np.array(markers)


@pytest.mark.parametrize("offset_s", [2.345, -1.5, 0.0417])
def test_known_injected_offset_is_recovered_within_one_frame(offset_s):
    """A 'video' of the same motion in camera pixels (30 fps, noisy centres, no stamps) starting
    `offset_s` after the recording: the estimate must land within one frame period."""
    t_s, markers = _virtual_run(40.0)
    cam = CameraRenderer()
    fps = 30.0
    video_t = np.arange(0.0, 25.0, 1.0 / fps)
    rec_t = video_t + 8.0 + offset_s           # recording time of each video frame
    truth_at = np.stack([np.stack([np.interp(rec_t, t_s, markers[:, k, d]) for d in range(2)], axis=-1)
                         for k in range(markers.shape[1])], axis=1)
    px = cam.project(truth_at) + np.random.default_rng(1).normal(0, 0.3, truth_at.shape)
    ref = motion_signal(t_s, markers)
    q = motion_signal(video_t, px)
    est = estimate_offset(t_s, ref, video_t, q, max_lag_s=20.0)
    assert abs(est.offset_s - (8.0 + offset_s)) < 1.0 / fps
    assert est.correlation > 0.8


def test_offset_needs_overlap_and_samples():
    t = np.linspace(0, 1, 50)
    with pytest.raises(ValueError, match="too few"):
        estimate_offset(t[:3], t[:3], t, t, 1.0)
    with pytest.raises(ValueError, match="overlap"):
        long_t = np.linspace(0, 10, 500)            # 10 s of video against 1 s of recording
        estimate_offset(t, np.sin(t), long_t, np.sin(long_t), max_lag_s=0.5)


def test_motion_signal_is_speed_of_the_centroid():
    t = np.linspace(0, 1, 101)
    pts = np.zeros((101, 2, 3))
    pts[:, :, 0] = 5.0 * t[:, None]
    np.testing.assert_allclose(motion_signal(t, pts), 5.0, rtol=1e-9)
