"""Pairing sensor frames with footage markers: interpolation, tolerance and every rejection reason."""

from __future__ import annotations

import numpy as np
import pytest

from softtwin.footage.labels import (
    PairingConfig,
    Strip,
    configuration_of,
    marker_speed,
    pair_labels,
    plausible,
    sensor_outliers,
)

STRIP = Strip(rest_s_mm=(15.0, 32.0, 49.0), base_rest_mm=(15.0, 0.0))
MS = 1_000_000


def straight(dy: float = 0.0) -> np.ndarray:
    """A plausible 3-marker strip, the distal markers lifted by dy (mm)."""
    return np.array([[15.0, 0.0], [32.0, dy / 2], [49.0, dy]])


def test_exact_stamp_takes_that_frame():
    ft = np.array([0, 100 * MS])
    fp = np.stack([straight(0.0), straight(1.0)])
    p = pair_labels(np.array([100 * MS]), ft, fp, STRIP, PairingConfig(max_speed_mm_s=100))
    assert p.reason.tolist() == [""]
    np.testing.assert_array_equal(p.labels_mm[0], straight(1.0))


def test_interpolates_linearly_between_the_frames_around_a_sensor_frame():
    ft = np.array([0, 100 * MS])
    fp = np.stack([straight(0.0), straight(1.0)])
    p = pair_labels(np.array([25 * MS, 50 * MS]), ft, fp, STRIP,
                    PairingConfig(max_speed_mm_s=100, tolerance_ns=80 * MS))
    assert p.kept.all()
    np.testing.assert_allclose(p.labels_mm[0], straight(0.25))
    np.testing.assert_allclose(p.labels_mm[1], straight(0.5))


def test_nearest_within_the_tolerance_and_missing_beyond_it():
    ft = np.array([0, 100 * MS])
    fp = np.stack([straight(0.0), straight(0.2)])
    cfg = PairingConfig(mode="nearest", tolerance_ns=30 * MS)
    p = pair_labels(np.array([20 * MS, 50 * MS, 85 * MS, 200 * MS]), ft, fp, STRIP, cfg)
    assert p.reason.tolist() == ["", "missing", "", "missing"]
    np.testing.assert_array_equal(p.labels_mm[0], straight(0.0))
    np.testing.assert_array_equal(p.labels_mm[2], straight(0.2))


def test_interpolation_needs_a_frame_on_each_side_within_the_tolerance():
    ft = np.array([0, 200 * MS])
    fp = np.stack([straight(), straight()])
    p = pair_labels(np.array([50 * MS, -10 * MS, 300 * MS]), ft, fp, STRIP, PairingConfig(tolerance_ns=60 * MS))
    assert p.reason.tolist() == ["missing"] * 3
    assert np.isnan(p.labels_mm).all()


def test_a_frame_without_one_of_the_markers_is_occluded():
    occluded = straight()
    occluded[2] = np.nan
    p = pair_labels(np.array([0, 50 * MS]), np.array([0, 100 * MS]), np.stack([occluded, straight()]), STRIP)
    assert p.reason.tolist() == ["occluded", "occluded"]


def test_swapped_markers_or_a_moved_base_marker_are_mis_ordered():
    swapped = straight()[[0, 2, 1]]
    moved_base = straight() + np.array([5.0, 0.0])
    stretched = np.array([[15.0, 0.0], [32.0, 0.0], [60.0, 0.0]])       # longer than the layer allows
    assert not plausible(np.stack([swapped, moved_base, stretched]), STRIP, PairingConfig()).any()
    assert plausible(straight()[None], STRIP, PairingConfig()).all()
    ft = np.array([0, 100 * MS, 200 * MS])
    p = pair_labels(ft, ft, np.stack([swapped, moved_base, stretched]), STRIP)
    assert p.reason.tolist() == ["mis_ordered"] * 3


def test_markers_moving_faster_than_the_limit_are_too_fast():
    ft = np.array([0, 100 * MS, 200 * MS])
    fp = np.stack([straight(0.0), straight(1.0), straight(6.0)])          # 10 mm/s, then 50 mm/s
    speed = marker_speed(ft, fp, 250 * MS)
    np.testing.assert_allclose(speed, [10.0, 30.0, 50.0])
    p = pair_labels(np.array([50 * MS, 150 * MS, 0]), ft, fp, STRIP, PairingConfig(max_speed_mm_s=20.0))
    assert p.reason.tolist() == ["", "too_fast", ""]
    counts = p.counts()
    assert counts == {"kept": 2, "missing": 0, "occluded": 0, "mis_ordered": 0, "too_fast": 1, "sensor_outlier": 0}


def test_sensor_frames_the_ffnn_stage_would_drop_are_outliers():
    ranges = [(100.0, 200.0)] * 3
    values = np.array([[150.0, 150.0, 150.0], [150.0, 0.0, 150.0], [150.0, 224.0, 150.0], [150, np.nan, 150]])
    assert sensor_outliers(values, ranges).tolist() == [False, True, False, True]


def test_each_sensor_frame_gets_the_configuration_commanded_last_before_it():
    got = configuration_of(np.array([5, 10, 15, 25, 40]), np.array([10, 20, 30]), np.array([0, 1, 2]))
    assert got.tolist() == [-1, 0, 0, 1, 2]


def test_bad_pairing_options_are_refused():
    with pytest.raises(ValueError, match="interpolate or nearest"):
        PairingConfig(mode="closest")
    with pytest.raises(ValueError, match="positive"):
        PairingConfig(tolerance_ns=0)


def test_the_strip_is_measured_from_the_units_own_footage():
    """A unit whose markers are glued 1.5 mm off their nominal places is a plausible strip once measured;
    a swapped pair of ids is still mis-ordered against the measured strip."""
    glued = np.array([[15.8, 0.4], [34.0, 0.4], [49.5, 0.4]])
    rng = np.random.default_rng(0)
    frames = glued + rng.normal(0.0, 0.05, (40, 3, 2))
    assert not plausible(frames[:1], STRIP, PairingConfig(chord_slack_mm=0.2)).all()
    measured = Strip.measured(frames, STRIP)
    assert np.allclose(measured.base_rest_mm, glued[0], atol=0.05)
    assert np.allclose(np.diff(measured.rest_s_mm), [18.2, 15.5], atol=0.1)
    assert plausible(frames, measured, PairingConfig(chord_slack_mm=0.2)).all()
    swapped = frames[:1][:, [0, 2, 1]]
    assert not plausible(swapped, measured, PairingConfig()).any()


def test_too_few_full_frames_keep_the_nominal_strip():
    frames = np.full((5, 3, 2), np.nan)
    assert Strip.measured(frames, STRIP) is STRIP
