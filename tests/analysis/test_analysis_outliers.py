"""The Hampel identifier against hand-checked series."""

from __future__ import annotations

import numpy as np
import pytest

from softtwin.analysis.analyze import branches, loading_direction, pair_by_stamp
from softtwin.analysis.outliers import MAD_SCALE, HampelConfig, hampel


def test_spikes_are_found_and_replaced_by_the_median():
    rng = np.random.default_rng(0)
    x = np.sin(np.linspace(0, 6, 400)) + rng.normal(0, 0.01, 400)
    spikes = [17, 18, 150, 399, 0]
    x[spikes] += [2.0, 1.5, -3.0, 1.0, -1.0]
    r = hampel(x, HampelConfig(window=7, k=3.0, min_sigma=0.02))     # floor: twice the noise
    assert set(np.flatnonzero(r.outlier)) == set(spikes)
    assert np.all(np.abs(r.cleaned[spikes] - np.sin(np.linspace(0, 6, 400))[spikes]) < 0.05)
    assert np.array_equal(r.cleaned[~r.outlier], x[~r.outlier])


def test_the_definition_on_a_small_series():
    x = np.array([1.0, 1.1, 0.9, 1.0, 5.0, 1.05, 0.95, 1.0, 1.0])
    r = hampel(x, HampelConfig(window=5, k=3.0))
    win = x[2:7]
    med = np.median(win)
    assert r.median[4] == pytest.approx(med)
    assert r.sigma[4] == pytest.approx(MAD_SCALE * np.median(np.abs(win - med)))
    assert r.outlier.tolist() == [False] * 4 + [True] + [False] * 4


def test_monotone_steps_and_quantised_plateaus_are_kept():
    ramp = np.concatenate([np.zeros(20), np.linspace(0, 1.5, 15), np.full(20, 1.5)])
    assert hampel(ramp, HampelConfig(min_sigma=0.0)).count == 0
    quantised = np.round(1.0 + 0.04 * np.random.default_rng(1).standard_normal(300), 1)
    assert hampel(quantised, HampelConfig(min_sigma=0.05)).count == 0
    assert hampel(quantised, HampelConfig(min_sigma=0.0)).count > 0      # why the floor is there


def test_missing_values_are_ignored_not_flagged():
    x = np.array([1.0, np.nan, 1.0, 1.0, 9.0, np.nan, np.nan, 1.0, 1.0])
    r = hampel(x, HampelConfig(window=5, k=3.0, min_sigma=0.01))
    assert r.outlier.tolist() == [False, False, False, False, True, False, False, False, False]
    assert np.isnan(r.cleaned[[1, 5, 6]]).all()
    assert hampel(np.full(5, np.nan)).count == 0 and hampel(np.zeros(0)).count == 0


def test_config_is_validated():
    for bad in ({"window": 4}, {"window": 1}, {"window": 7.0}, {"k": 0}, {"k": float("nan")}, {"min_sigma": -1}):
        with pytest.raises(ValueError):
            HampelConfig(**bad)
    with pytest.raises(ValueError):
        hampel(np.zeros((3, 3)))


def test_direction_branches_and_pairing():
    p = np.concatenate([np.linspace(0, 1, 20), np.full(5, 1.0), np.linspace(1, 0, 20)])
    d = loading_direction(p, deadband=0.02, lag=2)
    assert d[0] == 0 and (d[3:24] == 1).all() and (d[27:] == -1).all()
    y = np.where(d >= 0, p * 0.8, p * 0.8 + 0.1)          # unloading 0.1 above
    b = branches(p, y, d, "pressure", "y", bins=5, min_samples=2)
    s = b.summary()
    assert s["mean_gap"] == pytest.approx(0.1, abs=0.04) and s["bins_with_both_branches"] >= 3
    t = np.array([0, 100, 200, 300], dtype=np.int64)
    assert pair_by_stamp(np.array([0, 140, 160, 900]), t, 50).tolist() == [0, 1, 2, -1]
    assert pair_by_stamp(np.array([5]), np.zeros(0, dtype=np.int64), 50).tolist() == [-1]
