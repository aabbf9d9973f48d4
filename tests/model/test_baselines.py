"""The baselines a network is measured against: ridge and nearest neighbours, numpy and their ONNX graphs."""

import json

import numpy as np
import onnxruntime as ort
import pytest

from softtwin.model.calibrate import CalibrationConfig, CalibrationError, calibrate_baseline, write_baseline
from softtwin.model.dataset import Dataset
from softtwin.model.neighbours import fit_neighbours
from softtwin.model.ridge import fit_ridge


def _data(n=400, seed=0):
    rng = np.random.default_rng(seed)
    x = rng.uniform(0, 5000, size=(n, 16))
    y = np.c_[np.sin(x[:, :6] / 1500.0) * 20, np.cos(x[:, 6:12] / 2000.0) * 10]
    return x, y


def _onnx(path, x):
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    return sess.run(["markers"], {"sensors": x})[0]


def test_neighbours_find_the_training_label_of_a_training_input():
    x, y = _data()
    idx = np.arange(len(x))
    m = fit_neighbours(x, y, idx[:300], idx[300:])
    assert m.k in (1, 3, 5, 10)
    np.testing.assert_allclose(m.predict(x[:5]), y[:5], atol=1e-3)  # distance 0 dominates the weights


def test_neighbours_pick_k_on_validation_and_beat_the_mean():
    x, y = _data(800)
    idx = np.arange(len(x))
    m = fit_neighbours(x, y, idx[:600], idx[600:700])
    test = idx[700:]
    err = np.sqrt(((m.predict(x[test]) - y[test]) ** 2).mean())
    assert err < 0.8 * np.sqrt(((y[test] - y[:600].mean(0)) ** 2).mean())


@pytest.mark.parametrize("kind", ["ridge", "neighbours"])
def test_baseline_onnx_matches_numpy_and_carries_its_metadata(tmp_path, kind):
    x, y = _data()
    ds = Dataset(inputs=x, targets=y, input_names=[f"s{i}" for i in range(16)],
                 target_names=[f"m{i // 2}.{'xy'[i % 2]}" for i in range(12)], meta={"generator": "test"})
    model, card = calibrate_baseline(ds, kind, CalibrationConfig(split="random", seed=1))
    path, card_path = write_baseline(model, card, tmp_path / f"{kind}.onnx")
    q = _data(50, seed=9)[0]
    np.testing.assert_allclose(_onnx(path, q), model.predict(q), rtol=1e-9, atol=1e-9)
    saved = json.loads(card_path.read_text())
    assert saved["network"]["architecture"] == kind
    assert saved["errors"]["test"]["n"] > 0
    meta = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"]).get_modelmeta().custom_metadata_map
    assert meta["softtwin.kind"] == kind and meta["output_units"] == "mm"


def test_an_unknown_baseline_is_refused():
    x, y = _data(50)
    ds = Dataset(inputs=x, targets=y, input_names=[f"s{i}" for i in range(16)],
                 target_names=[f"t{i}" for i in range(12)], meta={})
    with pytest.raises(CalibrationError, match="unknown baseline 'cubic'"):
        calibrate_baseline(ds, "cubic", CalibrationConfig(split="random"))


def test_ridge_is_exact_on_a_linear_map():
    x, _ = _data()
    w = np.random.default_rng(3).normal(size=(16, 12))
    y = x @ w + 5.0
    idx = np.arange(len(x))
    m = fit_ridge(x, y, idx[:300], idx[300:], alphas=(1e-9,))
    np.testing.assert_allclose(m.predict(x[300:]), y[300:], rtol=1e-6, atol=1e-4)


def test_a_network_card_carries_both_baselines_on_its_own_split():
    from softtwin.model.calibrate import calibrate

    x, y = _data(300)
    contact = np.arange(300) % 4 == 0
    ds = Dataset(inputs=x, targets=y, input_names=[f"s{i}" for i in range(16)],
                 target_names=[f"m{i // 2}.{'xy'[i % 2]}" for i in range(12)], contact=contact, meta={})
    card = calibrate(ds, CalibrationConfig(split="random", seed=2, epochs=30, restarts=1)).card
    assert set(card["baselines"]) == {"ridge", "neighbours"}
    for kind, b in card["baselines"].items():
        assert b["test"]["n"] == card["split"]["sizes"]["test"]
        assert np.isfinite(b["test"]["marker_rmse_mm_overall"]) and "test_contact" in b and "test_free" in b
    assert "alpha" in card["baselines"]["ridge"]["chosen"] and "k" in card["baselines"]["neighbours"]["chosen"]
