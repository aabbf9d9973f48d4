"""trainbr: the Jacobian against hand formulas and finite differences, the evidence framework, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from softtwin.model.network import MinMaxScaling
from softtwin.model.trainbr import (
    Dims,
    TrainbrConfig,
    TrainingError,
    forward_scaled,
    jacobian,
    nguyen_widrow,
    normal_equations,
    pack,
    trainbr,
    trainbr_scaled,
    unpack,
)


def _fd_jacobian(params, xp, dims, h=1e-6):
    cols = []
    for p in range(params.size):
        e = np.zeros_like(params)
        e[p] = h
        yp, _ = forward_scaled(params + e, xp, dims)
        ym, _ = forward_scaled(params - e, xp, dims)
        cols.append(((yp - ym) / (2 * h)).ravel())
    return np.stack(cols, axis=1)


def test_jacobian_tiny_case_by_hand():
    # y = w2 * tanh(w1 * x + b1) + b2, parameters [w1, b1, w2, b2]
    w1, b1, w2, b2 = 0.7, -0.3, 1.9, 0.25
    dims = Dims(1, 1, 1)
    params = pack(np.array([[w1]]), np.array([b1]), np.array([[w2]]), np.array([b2]))
    np.testing.assert_array_equal(params, [w1, b1, w2, b2])
    x = np.array([[-0.8], [0.1], [0.6]])
    a = np.tanh(w1 * x[:, 0] + b1)
    hand = np.column_stack([w2 * (1 - a ** 2) * x[:, 0], w2 * (1 - a ** 2), a, np.ones(3)])
    y, _ = forward_scaled(params, x, dims)
    np.testing.assert_allclose(y[:, 0], w2 * a + b2, rtol=1e-15)
    j = jacobian(params, x, dims)
    np.testing.assert_allclose(j, hand, rtol=1e-14)
    np.testing.assert_allclose(j, _fd_jacobian(params, x, dims), rtol=1e-8, atol=1e-10)


def test_jacobian_against_finite_differences_and_normal_equations():
    rng = np.random.default_rng(4)
    dims = Dims(3, 4, 2)
    params = rng.normal(size=dims.n_params)
    xp = rng.uniform(-1, 1, (9, 3))
    tp = rng.uniform(-1, 1, (9, 2))
    j = jacobian(params, xp, dims)
    assert j.shape == (18, dims.n_params)
    np.testing.assert_allclose(j, _fd_jacobian(params, xp, dims), rtol=1e-7, atol=1e-9)
    jj, jr, sse = normal_equations(params, xp, tp, dims)
    y, _ = forward_scaled(params, xp, dims)
    r = (y - tp).ravel()
    np.testing.assert_allclose(jj, j.T @ j, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(jr, j.T @ r, rtol=1e-12, atol=1e-12)
    assert sse == pytest.approx(r @ r, rel=1e-13)
    w1, b1, w2, b2 = unpack(params, dims)
    np.testing.assert_array_equal(pack(w1, b1, w2, b2), params)


def test_normal_equations_at_full_size():
    rng = np.random.default_rng(5)
    dims = Dims(16, 10, 12)
    params = nguyen_widrow(dims, rng)
    xp = rng.uniform(-1, 1, (30, 16))
    tp = rng.uniform(-1, 1, (30, 12))
    j = jacobian(params, xp, dims)
    jj, jr, _ = normal_equations(params, xp, tp, dims)
    y, _ = forward_scaled(params, xp, dims)
    np.testing.assert_allclose(jj, j.T @ j, rtol=1e-11, atol=1e-11)
    np.testing.assert_allclose(jr, j.T @ (y - tp).ravel(), rtol=1e-11, atol=1e-11)


def test_nguyen_widrow_initialisation():
    dims = Dims(16, 10, 12)
    params = nguyen_widrow(dims, np.random.default_rng(0))
    w1, b1, w2, b2 = unpack(params, dims)
    mag = 2 * 0.7 * 10 ** (1 / 16)                  # initnw magnitude, times the tanh active range [-2, 2]
    np.testing.assert_allclose(np.linalg.norm(w1, axis=1), mag, rtol=1e-12)
    np.testing.assert_allclose(np.abs(b1), mag * np.abs(np.linspace(-1, 1, 10)), rtol=1e-12)
    assert np.all(np.abs(w2) <= 1) and np.all(np.abs(b2) <= 1)
    assert not np.array_equal(params, nguyen_widrow(dims, np.random.default_rng(1)))


def _teacher_data(n=300, noise=0.01, seed=0):
    """Targets from a fixed random 16-10-12 tanh network plus small noise."""
    dims = Dims(16, 10, 12)
    teacher = nguyen_widrow(dims, np.random.default_rng(99))
    rng = np.random.default_rng(seed)
    x = rng.uniform(1000, 5000, (n, 16))
    y, _ = forward_scaled(teacher, MinMaxScaling.fit(x).apply(x), dims)
    return x, 40 * y + 100 + rng.normal(0, noise * 40, y.shape), dims


def test_trainbr_learns_a_known_smooth_function():
    x, t, dims = _teacher_data(n=300, noise=0.01)
    seen = []
    res = trainbr(x[:240], t[:240], TrainbrConfig(epochs=150, seed=0), progress=seen.append)
    assert res.stop_reason in ("mu_max", "epochs", "min_grad")
    assert 0 < res.gamma < res.n_params == dims.n_params
    assert res.alpha > 0 and res.beta > 0
    assert seen and seen[-1].epoch == res.epochs and all(0 <= i.gamma <= res.n_params for i in seen)
    # training error at the noise level; held-out error a small fraction of the target spread
    noise_var = (0.01 * 40) ** 2
    train_mse = np.mean((res.network.forward(x[:240]) - t[:240]) ** 2)
    test_mse = np.mean((res.network.forward(x[240:]) - t[240:]) ** 2)
    assert train_mse < 2 * noise_var
    assert test_mse < 0.02 * np.var(t[240:])
    # history is consistent with the objective
    h = res.history
    np.testing.assert_allclose(h["perf"], h["beta"] * h["sse"] + h["alpha"] * h["ssw"], rtol=1e-12)


def test_evidence_framework_prunes_parameters_on_few_noisy_samples():
    # 2 informative inputs of 16 (the rest pure noise), a 1-D target: far fewer effective parameters
    rng = np.random.default_rng(7)
    x = rng.uniform(-1, 1, (120, 16))
    t = np.sin(2 * x[:, :1]) * x[:, 1:2] + rng.normal(0, 0.05, (120, 1))
    res = trainbr(x, t, TrainbrConfig(hidden=10, epochs=200, seed=1))
    assert 0 < res.gamma < 0.8 * res.n_params


def test_same_seed_bit_identical_different_seed_differs():
    x, t, _ = _teacher_data(n=120)
    cfg = TrainbrConfig(epochs=25, seed=3)
    a = trainbr(x, t, cfg)
    b = trainbr(x, t, cfg)
    c = trainbr(x, t, TrainbrConfig(epochs=25, seed=4))
    assert a.network.equal_weights(b.network)
    np.testing.assert_array_equal(a.params, b.params)
    assert a.gamma == b.gamma and a.epochs == b.epochs
    assert not np.array_equal(a.params, c.params)


def test_progress_can_stop_and_epoch_limit():
    x, t, _ = _teacher_data(n=80)
    res = trainbr(x, t, TrainbrConfig(epochs=100), progress=lambda info: info.epoch >= 3)
    assert res.stop_reason == "stopped" and res.epochs == 3
    res = trainbr(x, t, TrainbrConfig(epochs=2, mu_max=1e30))
    assert res.stop_reason in ("epochs", "min_grad") and res.epochs <= 2
    res = trainbr(x, t, TrainbrConfig(epochs=0))
    assert res.epochs == 0 and res.network.shape == (16, 10, 12)


def test_constant_columns_train_without_nan():
    x, t, _ = _teacher_data(n=100)
    x = x.copy()
    t = t.copy()
    x[:, 5] = 4242.0                     # a dead sensor channel
    t[:, :2] = [0.0, 0.0]                # a fixed base marker
    res = trainbr(x, t, TrainbrConfig(epochs=30))
    y = res.network.forward(x)
    assert np.all(np.isfinite(y))
    np.testing.assert_allclose(y[:, :2], 0.0, atol=1e-3)


def test_bad_training_data():
    x, t, _ = _teacher_data(n=20)
    xn = x.copy()
    xn[3, 2] = np.nan
    with pytest.raises(TrainingError, match="inputs contain NaN"):
        trainbr(xn, t)
    tn = t.copy()
    tn[0, 0] = np.inf
    with pytest.raises(TrainingError, match="targets contain NaN"):
        trainbr(x, tn)
    with pytest.raises(TrainingError, match="must be"):
        trainbr(x, t[:10])
    with pytest.raises(TrainingError, match="hidden"):
        TrainbrConfig(hidden=0)
    with pytest.raises(TrainingError, match="mu_dec"):
        TrainbrConfig(mu_dec=2.0)


def test_scaled_core_stops_at_its_epoch_budget():
    # its speed is `softtwin bench network`'s and the calibration's business, not a clock in a test
    rng = np.random.default_rng(0)
    xp = rng.uniform(-1, 1, (1000, 16))
    tp = np.tanh(xp @ rng.normal(0, 0.5, (16, 12)))
    _, info = trainbr_scaled(xp, tp, TrainbrConfig(epochs=20, mu_max=1e30))
    assert info["epochs"] <= 20


def test_no_denormals_reach_lapack():
    # weights only the regulariser acts on decay geometrically; denormals would slow LAPACK ~6x
    rng = np.random.default_rng(2)
    dims = Dims(4, 3, 2)
    xp = rng.uniform(-1, 1, (40, 4))
    tp = np.column_stack([np.zeros(40), np.tanh(xp[:, 0])])     # output 0 constant (a fixed marker)
    params0 = nguyen_widrow(dims, rng)
    params0[dims.n_hidden_params:dims.n_hidden_params + 4] = 1e-200   # W2 row 0 and b2[0]
    jj, jr, _ = normal_equations(params0, xp, tp, dims)
    tiny = np.finfo(float).tiny
    assert not np.any((jj != 0) & (np.abs(jj) < tiny)) and not np.any((jr != 0) & (np.abs(jr) < tiny))
    w, info = trainbr_scaled(xp, tp, TrainbrConfig(hidden=3, epochs=5, mu_max=1e30), params0=params0)
    assert not np.any((w != 0) & (np.abs(w) < 1e-150))
    assert info["epochs"] >= 1
