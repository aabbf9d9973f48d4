"""The accuracy report's plumbing on a small run (the figures come from `python -m softtwin.sim.accuracy`)."""

import math

from softtwin.sim.accuracy import AccuracyConfig, accuracy_report


def test_small_report_without_the_network(profile):
    rep = accuracy_report(profile, AccuracyConfig(train_n=120, test_n=30, recal_n=8, network=False))
    for section in ("unit_a", "unit_b", "unit_b_recalibrated"):
        assert set(rep[section]) == {"linear", "ridge", "nearest_neighbour", "quadratic"}
        for scores in rep[section].values():
            assert math.isfinite(scores["marker_rmse_mm"]) and scores["marker_rmse_mm"] > 0
            assert 0 < scores["curve_rms_mm"] and scores["sample_p50_mm"] <= scores["sample_p95_mm"]
            assert "worst" in scores and scores["free_n"] > 0
