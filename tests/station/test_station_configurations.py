"""Calibration plans of the bellows rig and the settle detector (pure)."""

from __future__ import annotations

import numpy as np
import pytest

from softtwin.station.configurations import PlanConfig, SettleConfig, SettleDetector, parse_bands, plan


def test_pseudo_random_plan_stays_in_the_board_range_and_the_bands():
    bands = parse_bands("0-35,50-70")
    configs = plan(PlanConfig(count=500, angle_bands=bands, seed=4))
    assert [c.index for c in configs] == list(range(500))
    assert all(55 <= c.pressure <= 90 for c in configs)
    assert all(0 <= c.angle_deg <= 35 or 50 <= c.angle_deg <= 70 for c in configs)
    assert plan(PlanConfig(count=500, angle_bands=bands, seed=4)) == configs      # seeded
    assert len({c.angle_deg for c in configs}) > 40


def test_staircase_goes_up_and_down_at_each_angle():
    configs = plan(PlanConfig(kind="steps", count=20, steps=5))
    assert [c.pressure for c in configs[:10]] == [55, 62, 69, 76, 83, 90, 83, 76, 69, 62]
    assert configs[0].angle_deg == 0 and configs[-1].angle_deg == 120


@pytest.mark.parametrize("text,match", [("0-130", "within 0-120"), ("a-b", "whole degrees"), ("", "whole degrees")])
def test_bad_angle_bands(text, match):
    with pytest.raises(ValueError, match=match):
        parse_bands(text)


def test_bad_plans_are_refused():
    with pytest.raises(ValueError, match="within 55-90"):
        PlanConfig(pressure_range=(40, 90))
    with pytest.raises(ValueError, match="configurations"):
        PlanConfig(count=0)


def test_settle_detector_sees_a_step_settle_through_the_noise():
    ranges = [(0.0, 100.0)] * 16
    rng = np.random.default_rng(0)
    det = SettleDetector(ranges, SettleConfig(window=6, tolerance=0.015))
    level = 50 + 30 * (1 - np.exp(-np.arange(40) * 0.05 / 0.15))      # a first-order step at 20 Hz
    changes = [det.update(np.full(16, v) + rng.normal(0, 0.9, 16)) for v in level]
    assert np.isinf(changes[:5]).all()
    moving = [det.settled(c) for c in changes[5:9]]
    still = [det.settled(c) for c in changes[30:]]
    assert not any(moving) and all(still)
