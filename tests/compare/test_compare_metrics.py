"""Errors: marker distances, curve distance against analytic cases, statistics with missing values."""

from __future__ import annotations

import numpy as np
import pytest

from softtwin.compare.metrics import compare_markers, curve_distance, error_stats, point_polyline_distance, truth_curve


def test_point_polyline_distance_segments_and_ends():
    line = np.array([[0.0, 0, 0], [10, 0, 0], [10, 10, 0]])
    pts = np.array([[5.0, 3, 0], [-4, 3, 0], [12, 5, 0], [10, 0, 7]])
    np.testing.assert_allclose(point_polyline_distance(pts, line), [3, 5, 2, 7])


def test_curve_distance_of_a_shifted_straight_strip():
    truth = np.column_stack([np.linspace(0, 100, 6), np.zeros(6), np.zeros(6)])
    pred_curve = np.column_stack([np.linspace(0, 100, 50), np.full(50, 2.0), np.zeros(50)])
    mean, mx = curve_distance(pred_curve, truth)
    assert mean == pytest.approx(2.0) and mx == pytest.approx(2.0)


def test_curve_distance_of_an_arc_against_its_chord_polyline():
    """Truth: markers on a circle of radius 50; reconstruction: the same circle densely: ~0."""
    a = np.linspace(0, np.pi / 2, 6)
    truth = np.column_stack([50 * np.sin(a), 50 * (1 - np.cos(a)), np.zeros(6)])
    b = np.linspace(0, np.pi / 2, 400)
    dense = np.column_stack([50 * np.sin(b), 50 * (1 - np.cos(b)), np.zeros(400)])
    mean, mx = curve_distance(dense, truth)
    assert mx < 0.05


def test_curve_distance_missing_inputs_are_nan():
    truth = np.column_stack([np.arange(3.0), np.zeros(3), np.zeros(3)])
    assert np.isnan(curve_distance(None, truth)).all()
    assert np.isnan(curve_distance(truth, np.full((3, 3), np.nan))).all()
    assert truth_curve(np.array([[0.0, 0, 0], [0, 0, 0]])) is None      # coincident markers


def test_error_stats_ignore_nan_and_empty():
    s = error_stats([1.0, np.nan, 3.0])
    assert s.n == 2 and s.mean == 2.0 and s.rmse == pytest.approx(np.sqrt(5)) and s.max == 3.0
    assert error_stats([np.nan]).n == 0 and np.isnan(error_stats([]).mean)


def test_compare_markers_tip_is_last_marker():
    t = np.array([0, 1], dtype=np.int64)
    truth = np.zeros((2, 3, 3))
    truth[:, :, 0] = [0, 10, 20]
    pred = truth.copy()
    pred[:, 2, 1] = 4.0
    c = compare_markers("x", t, np.array([0, 1, 2]), pred, truth)
    np.testing.assert_allclose(c.tip_error_mm, 4.0)
    np.testing.assert_allclose(c.marker_error_mm[:, :2], 0.0)
    s = c.summary()
    assert s["per_marker"][2]["rmse"] == pytest.approx(4.0) and s["pairs"] == 2
    assert s["curve_max"]["max"] > 0
