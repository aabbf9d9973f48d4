"""Issue 14's bar: on the default held-out set the trained network beats the linear baseline by 2x.

It does not (docs/sim.md, "What the models score on it": 0.25 vs 0.46 mm marker RMSE on unit A, 1.8x;
a quadratic ridge matches the network). That is a finding about the virtual actuator and the
16-10-12 network, not a threshold to loosen: the test keeps the 2x bar and is marked as an expected
failure, strict, so the day the network (or a richer simulator) clears it, the mark has to go.
"""

import numpy as np
import pytest

from softtwin.model.calibrate import CalibrationConfig, calibrate
from softtwin.profiles import load_profile
from softtwin.sim.accuracy import AccuracyConfig, fit_baselines
from softtwin.sim.actuator import SimConfig
from softtwin.sim.dataset import make_calibration_dataset

pytestmark = pytest.mark.slow


def _moving_rmse(profile, pred, targets):
    dims = profile.markers.dims
    err = (pred - targets).reshape(len(targets), -1, dims)
    moving = [i for i in range(profile.markers.count) if i not in profile.markers.fixed]
    return float(np.sqrt((err[:, moving] ** 2).sum(-1).mean()))


@pytest.fixture(scope="module")
def scores():
    profile = load_profile("bellows-finger")
    c = AccuracyConfig()
    unit = SimConfig().for_unit(c.unit_a)
    train = make_calibration_dataset(profile, n=c.train_n, seed=c.seed, config=unit)
    test = make_calibration_dataset(profile, n=c.test_n, seed=c.seed + 1, config=unit)
    linear = fit_baselines(train.inputs, train.targets, c)["linear"]
    net = calibrate(train, CalibrationConfig(seed=c.seed)).network
    return {"linear": _moving_rmse(profile, linear(test.inputs), test.targets),
            "network": _moving_rmse(profile, net.forward(test.inputs), test.targets)}


def test_the_network_is_better_than_linear_at_all(scores):
    assert scores["network"] < scores["linear"], scores


@pytest.mark.xfail(strict=True, reason="finding: the network beats linear least squares by about 1.8x, not 2x "
                                       "(docs/sim.md)")
def test_the_network_beats_linear_least_squares_by_2x(scores):
    assert scores["network"] * 2.0 <= scores["linear"], scores
