"""Calibration: split, errors, ONNX + model card, CLI adapters with clear errors."""

from __future__ import annotations

import argparse
import json
import zipfile

import numpy as np
import pytest
from model_helpers import FIXTURE_JSON, MARKER_NAMES, synthetic_dataset

from softtwin.cli.calibrate import add_calibrate_arguments, add_import_arguments, run_calibrate, run_import
from softtwin.model.calibrate import (
    CalibrationConfig,
    CalibrationError,
    calibrate,
    card_path_for,
    evaluate,
    evaluate_dataset,
    load_card,
    marker_groups,
    parameter_units,
    split_indices,
    write_model,
)
from softtwin.model.dataset import save_dataset
from softtwin.model.runtime import NetworkRuntime

SMALL = CalibrationConfig(epochs=60, restarts=2, seed=1)


@pytest.fixture(scope="module")
def small_ds():
    return synthetic_dataset(240, seed=0)


@pytest.fixture(scope="module")
def small_result(small_ds):
    return calibrate(small_ds, SMALL, dataset_path="synthetic.npz")


def test_split_70_15_15_seeded():
    s = split_indices(1000, seed=0)
    assert {k: len(v) for k, v in s.items()} == {"train": 700, "validation": 150, "test": 150}
    allidx = np.concatenate(list(s.values()))
    assert np.array_equal(np.sort(allidx), np.arange(1000))
    again = split_indices(1000, seed=0)
    assert all(np.array_equal(s[k], again[k]) for k in s)
    assert not np.array_equal(s["test"], split_indices(1000, seed=1)["test"])
    with pytest.raises(CalibrationError, match="at least 2"):
        split_indices(1, 0)


def test_marker_groups_and_units():
    assert marker_groups(MARKER_NAMES)[1] == ("m1", [2, 3])
    assert len(marker_groups([f"m{i}.{a}" for i in range(3) for a in "xyz"])) == 3
    assert marker_groups(["m0.x", "m0.y", "m1.x"]) is None           # unequal axes
    assert marker_groups(["a", "b"]) is None
    assert parameter_units(["tip.x", "tip.angle", "k"]) == ["mm", "rad", ""]
    assert parameter_units(["a", "b"], {"pose_units": ["rad", "mm"]}) == ["rad", "mm"]
    assert parameter_units(["a", "b"], {"units": {"pose_targets": "rad"}}) == ["rad", "rad"]
    assert parameter_units(["bellow_1.rz_rad"]) == ["rad"]


def test_calibrate_errors_and_card(small_ds, small_result):
    r = small_result
    card = r.card
    assert card["format"] == "softtwin.model-card/1" and card["kind"] == "markers"
    assert card["dataset"]["sha256"] == small_ds.sha256() and card["dataset"]["samples"] == 240
    assert card["dataset"]["path"].endswith("synthetic.npz")
    assert card["split"]["seed"] == 1 and card["split"]["sizes"] == {"train": 168, "validation": 36, "test": 36}
    hp = card["hyperparameters"]
    assert (hp["hidden"], hp["epochs"], hp["restarts"], hp["mu_dec"], hp["mu_inc"], hp["mu_max"]) == \
        (10, 60, 2, 0.1, 10.0, 1e10)
    tr = card["training"]
    assert tr["seconds"] > 0 and len(tr["restarts"]) == 2 and 0 < tr["gamma"] < tr["n_params"] == 302
    chosen = tr["restarts"][tr["chosen_restart"]]
    assert chosen["validation_mse_scaled"] == min(x["validation_mse_scaled"] for x in tr["restarts"])
    for split in ("train", "validation", "test"):
        e = card["errors"][split]
        assert e["n"] == card["split"]["sizes"][split]
        assert e["mse_scaled"] > 0 and 0 < e["nmse"] < 0.05
        assert list(e["marker_rmse_mm"]) == [f"m{i}" for i in range(6)]
        assert e["marker_rmse_mm"]["m0"] < 1e-6                       # the fixed base marker
        assert 0 < e["marker_rmse_mm_overall"] < 2.0
        assert e["marker_dims"] == 2
    assert "test_contact" in card["errors"] and "test_free" in card["errors"]
    assert card["errors"]["test_contact"]["n"] + card["errors"]["test_free"]["n"] == 36
    assert card["input_names"] == list(small_ds.input_names) and card["output_names"] == list(MARKER_NAMES)
    assert {"python", "numpy", "scipy", "onnx", "onnxruntime", "softtwin"} <= set(card["software"])
    # the overall RMSE is the RMS of the per-marker RMSEs (equal counts)
    e = card["errors"]["test"]
    assert e["marker_rmse_mm_overall"] == pytest.approx(
        np.sqrt(np.mean(np.square(list(e["marker_rmse_mm"].values())))), rel=1e-12)
    json.dumps(card)


def test_calibration_is_reproducible(small_ds, small_result):
    again = calibrate(small_ds, SMALL)
    assert again.network.equal_weights(small_result.network)


def test_exported_model_matches_numpy_and_card_beside_it(tmp_path, small_ds, small_result):
    model, card_file = write_model(small_result, tmp_path / "model.onnx")
    assert card_file == tmp_path / "model.card.json" == card_path_for(model)
    card = load_card(model)
    assert card["model"]["file"] == "model.onnx" and card["model"]["dtype"] == "float64"
    assert card["errors"]["test"]["n"] == 36
    rt = NetworkRuntime(model, n_inputs=16)
    assert rt.output_tensor == "markers" and rt.metadata["dataset_sha256"] == small_ds.sha256()
    assert rt.output_units == "mm" and rt.output_names == MARKER_NAMES
    x = small_ds.inputs
    np.testing.assert_allclose(rt.run_batch(x), small_result.network.forward(x), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(rt.run_one(x[0]), small_result.network.forward(x[0]), rtol=1e-9, atol=1e-9)
    # the ONNX model evaluates like the network
    held_out = synthetic_dataset(60, seed=5)
    a = evaluate_dataset(rt, held_out)
    b = evaluate_dataset(small_result.network, held_out)
    assert a["all"]["marker_rmse_mm_overall"] == pytest.approx(b["all"]["marker_rmse_mm_overall"], rel=1e-9)
    assert {"contact", "free"} <= set(a)


def test_end_to_end_variant(small_ds):
    r = calibrate(small_ds, CalibrationConfig(epochs=40, restarts=1, end_to_end=True))
    assert r.kind == "pose" and r.network.n_out == 3
    e = r.errors["test"]["rmse_per_parameter"]
    assert e["tip.x"]["unit"] == "mm" and e["tip.angle"]["unit"] == "rad"
    assert e["tip.angle"]["rmse"] < 0.05
    assert r.card["output_units"] == ["mm", "mm", "rad"]
    with pytest.raises(CalibrationError, match="no pose_targets"):
        calibrate(synthetic_dataset(50, with_pose=False), CalibrationConfig(epochs=1, end_to_end=True))


def test_bone_error_hook(small_ds):
    def bone_error(pred, pose):     # "bone" = the tip marker against the pose's tip position
        return np.linalg.norm(pred[:, 10:12] - pose[:, :2], axis=1)[:, None]

    r = calibrate(small_ds, CalibrationConfig(epochs=30, restarts=1), bone_error=bone_error)
    e = r.errors["test"]
    assert e["bone_rmse_mm_overall"] == pytest.approx(e["marker_rmse_mm"]["m5"], rel=1e-9)
    with pytest.raises(CalibrationError, match="model outputs"):
        evaluate(r.network, small_ds.inputs, small_ds.targets[:, :4], names=MARKER_NAMES[:4])


# ------------------------------------------------------------------ CLI adapters
def _parse(add, argv):
    p = argparse.ArgumentParser()
    add(p)
    return p.parse_args(argv)


def test_cli_calibrate(tmp_path, capsys):
    ds_path = tmp_path / "ds.npz"
    save_dataset(ds_path, synthetic_dataset(150, seed=2))
    out = tmp_path / "models" / "f1.onnx"
    rc = run_calibrate(_parse(add_calibrate_arguments, [str(ds_path), "-o", str(out), "--epochs", "20",
                                                        "--restarts", "2", "--seed", "3"]))
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    assert out.is_file() and (tmp_path / "models" / "f1.card.json").is_file()
    assert "marker RMSE" in cap.out and "calibrate" in cap.err           # summary + progress bar
    card = load_card(out)
    assert card["split"]["seed"] == 3 and card["hyperparameters"]["restarts"] == 2
    rc = run_calibrate(_parse(add_calibrate_arguments, [str(ds_path), "-o", str(tmp_path / "e2e.onnx"),
                                                        "--epochs", "10", "--restarts", "1", "--end-to-end",
                                                        "--quiet", "--json"]))
    cap = capsys.readouterr()
    assert rc == 0 and json.loads(cap.out)["kind"] == "pose" and cap.err == ""
    assert NetworkRuntime(tmp_path / "e2e.onnx").output_tensor == "pose"


def _one_line_error(capsys, rc):
    cap = capsys.readouterr()
    assert rc == 2
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("softtwin: error: "), cap.err
    assert "Traceback" not in cap.err
    return lines[0]


def test_cli_calibrate_errors(tmp_path, capsys):
    args = lambda *a: _parse(add_calibrate_arguments, [*a, "-o", str(tmp_path / "m.onnx"), "--quiet"])  # noqa: E731
    assert "not found" in _one_line_error(capsys, run_calibrate(args(str(tmp_path / "missing.npz"))))
    (tmp_path / "junk.npz").write_bytes(b"not a zip at all")
    assert "not a readable dataset" in _one_line_error(capsys, run_calibrate(args(str(tmp_path / "junk.npz"))))
    # a dataset file with NaN (written around the Dataset checks)
    ds = synthetic_dataset(30)
    x = ds.inputs.copy()
    x[4, 2] = np.nan
    np.savez(tmp_path / "nan.npz", inputs=x, targets=ds.targets, input_names=np.array(ds.input_names),
             target_names=np.array(ds.target_names))
    assert "NaN" in _one_line_error(capsys, run_calibrate(args(str(tmp_path / "nan.npz"))))
    with zipfile.ZipFile(tmp_path / "other.npz", "w") as z:
        z.writestr("foo.npy", b"")
    assert "not a softtwin dataset" in _one_line_error(capsys, run_calibrate(args(str(tmp_path / "other.npz"))))
    save_dataset(tmp_path / "nopose.npz", synthetic_dataset(30, with_pose=False))
    assert "pose_targets" in _one_line_error(
        capsys, run_calibrate(_parse(add_calibrate_arguments, [str(tmp_path / "nopose.npz"), "--end-to-end",
                                                               "-o", str(tmp_path / "m.onnx")])))
    save_dataset(tmp_path / "tiny.npz", synthetic_dataset(1))
    assert "at least 2" in _one_line_error(capsys, run_calibrate(args(str(tmp_path / "tiny.npz"))))
    assert "is a directory" in _one_line_error(capsys, run_calibrate(_parse(
        add_calibrate_arguments, [str(tmp_path / "nopose.npz"), "-o", str(tmp_path), "--quiet"])))


def test_cli_import_matlab(tmp_path, capsys):
    out = tmp_path / "ref.onnx"
    rc = run_import(_parse(add_import_arguments, [str(FIXTURE_JSON), "-o", str(out)]))
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    card = load_card(out)
    assert card["kind"] == "imported" and card["verification"]["max_relative_error"] < 1e-6
    assert card["source"]["provenance"]["commit"] == "072fbf8"
    assert card["output_units"] == "px" and card["model"]["opset"] == 17
    assert NetworkRuntime(out, n_inputs=16).output_names[0] == "m1.x"
    assert "max relative error" in cap.out
    assert "not found" in _one_line_error(capsys, run_import(_parse(add_import_arguments,
                                                                    [str(tmp_path / "no.json")])))
    bad = tmp_path / "bad.json"
    bad.write_text('{"b1": [1, 2], ')
    assert "invalid JSON" in _one_line_error(capsys, run_import(_parse(add_import_arguments, [str(bad)])))
    d = json.loads(FIXTURE_JSON.read_text())
    del d["LW2_1"]
    bad.write_text(json.dumps(d))
    assert "missing key 'LW2_1'" in _one_line_error(capsys, run_import(_parse(add_import_arguments, [str(bad)])))
