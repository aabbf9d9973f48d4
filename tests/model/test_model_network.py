"""MlpNetwork, mapminmax, the 2018 JSON import and the ONNX export against the published formula."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import onnx
import pytest
from model_helpers import FIXTURE_JSON, input_ranges, published_formula

from softtwin.model.matlab_import import MatlabImportError, load_matlab_json, save_matlab_json
from softtwin.model.network import MinMaxScaling, MlpNetwork, NetworkError
from softtwin.model.onnx_export import build_onnx_model, export_onnx, model_metadata, network_from_onnx_model
from softtwin.model.runtime import NetworkRuntime


# ------------------------------------------------------------------ mapminmax
def test_mapminmax_maps_min_max_and_round_trips():
    rng = np.random.default_rng(0)
    data = rng.uniform(-50, 3000, (40, 5))
    s = MinMaxScaling.fit(data)
    y = s.apply(data)
    np.testing.assert_allclose(y.min(axis=0), -1.0, atol=1e-12)
    np.testing.assert_allclose(y.max(axis=0), 1.0, atol=1e-12)
    np.testing.assert_allclose(s.reverse(y), data, rtol=1e-13, atol=1e-10)
    np.testing.assert_allclose(s.reverse(s.apply(data[0])), data[0], rtol=1e-13)
    np.testing.assert_allclose(s.ranges(), np.stack([data.min(0), data.max(0)], axis=1), rtol=1e-12)


def test_mapminmax_constant_columns_do_not_divide_by_zero():
    data = np.column_stack([np.linspace(0, 1, 10), np.full(10, 7.5), np.full(10, 0.0)])
    with np.errstate(all="raise"):
        s = MinMaxScaling.fit(data)
        y = s.apply(data)
        back = s.reverse(y)
    assert np.all(np.isfinite(s.gain)) and np.all(s.gain != 0)
    np.testing.assert_array_equal(s.gain[1:], 1.0)
    np.testing.assert_allclose(y[:, 1:], 0.0)          # a constant channel feeds 0 into the network
    np.testing.assert_allclose(back, data, atol=1e-12)


def test_mapminmax_rejects_bad_settings():
    with pytest.raises(NetworkError, match="gain of 0"):
        MinMaxScaling([0.0, 1.0], [1.0, 0.0])
    with pytest.raises(NetworkError, match="same length"):
        MinMaxScaling([0.0, 1.0], [1.0])
    with pytest.raises(NetworkError, match="NaN"):
        MinMaxScaling.fit(np.array([[1.0], [np.nan]]))


# ------------------------------------------------------------------ network
def _small_net(n_in=3, h=4, n_out=2, seed=0) -> MlpNetwork:
    rng = np.random.default_rng(seed)
    return MlpNetwork(MinMaxScaling(rng.uniform(0, 10, n_in), rng.uniform(0.1, 1, n_in)),
                      rng.normal(size=(h, n_in)), rng.normal(size=h), rng.normal(size=(n_out, h)),
                      rng.normal(size=n_out), MinMaxScaling(rng.uniform(0, 10, n_out), rng.uniform(0.1, 1, n_out)))


def test_forward_single_and_batch_agree_and_arrays_are_frozen():
    net = _small_net()
    x = np.random.default_rng(1).uniform(0, 20, (7, 3))
    batch = net.forward(x)
    assert batch.shape == (7, 2)
    for i in range(7):
        np.testing.assert_allclose(net.forward(x[i]), batch[i], rtol=1e-14)
    with pytest.raises(ValueError):
        net.w1[0, 0] = 1.0
    with pytest.raises(NetworkError, match="expected 3 inputs"):
        net.forward(np.zeros(4))
    with pytest.raises(NetworkError, match=r"\(N, 3\)"):
        net.forward(np.zeros((2, 5)))
    assert net.n_params == 4 * 4 + 2 * 5 and net.shape == (3, 4, 2)


def test_network_rejects_inconsistent_shapes():
    net = _small_net()
    s_in, s_out = net.input_scaling, net.output_scaling
    with pytest.raises(NetworkError, match="b1 must have 4"):
        MlpNetwork(s_in, net.w1, np.zeros(3), net.w2, net.b2, s_out)
    with pytest.raises(NetworkError, match="w2 must be"):
        MlpNetwork(s_in, net.w1, net.b1, np.zeros((2, 5)), net.b2, s_out)
    with pytest.raises(NetworkError, match="input scaling has"):
        MlpNetwork(MinMaxScaling([0.0], [1.0]), net.w1, net.b1, net.w2, net.b2, s_out)
    with pytest.raises(NetworkError, match="NaN"):
        MlpNetwork(s_in, np.full((4, 3), np.nan), net.b1, net.w2, net.b2, s_out)
    with pytest.raises(NetworkError, match="input names"):
        MlpNetwork(s_in, net.w1, net.b1, net.w2, net.b2, s_out, input_names=("a",))


# ------------------------------------------------------------------ the 2018 network
def test_import_2018_json(net_json):
    net = load_matlab_json(FIXTURE_JSON)
    assert net.shape == (16, 10, 12)
    assert net.input_names[:5] == ("s0.r", "s0.g", "s0.b", "s0.c", "s1.r")
    assert net.output_names[:2] == ("m1.x", "m1.y") and net.output_names[-1] == "m6.y"
    assert net.input_units == "counts" and net.output_units == "px"
    r = net.input_scaling.ranges()
    np.testing.assert_allclose(r[0], [1260, 1599], atol=0.01)       # sensor0 R, as PROVENANCE.md says
    assert net.meta["source_sha256"] == hashlib.sha256(FIXTURE_JSON.read_bytes()).hexdigest()
    x = np.random.default_rng(0).uniform(r[:, 0], r[:, 1], (50, 16))
    np.testing.assert_allclose(net.forward(x), published_formula(net_json, x), rtol=1e-13)
    # at rest-like inputs the base marker (m6) is near x=328, y=31.6 px
    y = net.forward(r.mean(axis=1))
    assert 300 < y[10] < 360 and 0 < y[11] < 60


def _check_onnx_reproduces_formula(path_json, tmp_path, d):
    net = load_matlab_json(path_json)
    path = tmp_path / "ref.onnx"
    export_onnx(net, path)
    model = onnx.load(str(path))
    onnx.checker.check_model(model, full_check=True)
    assert model.opset_import[0].version == 17
    x = np.random.default_rng(2018).uniform(*input_ranges(d).T, size=(1000, 16))
    ref = published_formula(d, x)
    rt = NetworkRuntime(path, n_inputs=16)
    got = rt.run_batch(x)
    np.testing.assert_allclose(got, ref, rtol=1e-6, atol=0)
    rel = np.abs(got - ref) / np.abs(ref)
    assert rel.max() < 1e-6
    for i in range(0, 1000, 97):   # the single-sample path too
        np.testing.assert_allclose(rt.run_one(x[i]), ref[i], rtol=1e-6, atol=0)
    return model


def test_onnx_runtime_reproduces_published_formula(tmp_path, net_json):
    model = _check_onnx_reproduces_formula(FIXTURE_JSON, tmp_path, net_json)
    meta = model_metadata(model)
    assert json.loads(meta["input_names"])[0] == "s0.r"
    assert json.loads(meta["output_names"])[-1] == "m6.y"
    assert meta["input_units"] == "counts" and meta["output_units"] == "px"
    ops = [n.op_type for n in model.graph.node]
    assert ops == ["Sub", "Mul", "Add", "Gemm", "Tanh", "Gemm", "Sub", "Div", "Add"]


def test_shared_2018_json_matches_fixture_and_formula(tmp_path, shared_2018):
    shared = shared_2018 / "ffnn-16-10-12.json"
    assert shared.read_bytes() == FIXTURE_JSON.read_bytes(), "tests/data/model copy differs from the shared file"
    _check_onnx_reproduces_formula(shared, tmp_path, json.loads(shared.read_text()))


def test_float32_export_is_close(tmp_path, net_json):
    net = load_matlab_json(FIXTURE_JSON)
    export_onnx(net, tmp_path / "f32.onnx", dtype="float32")
    rt = NetworkRuntime(tmp_path / "f32.onnx")
    assert rt.dtype == np.float32
    x = np.random.default_rng(3).uniform(*input_ranges(net_json).T, size=(200, 16))
    span = 2.0 / net.output_scaling.gain
    err = np.abs(rt.run_batch(x) - net.forward(x)) / span
    assert err.max() < 1e-4


def test_onnx_round_trip_to_network(net_json):
    net = load_matlab_json(FIXTURE_JSON)
    back = network_from_onnx_model(build_onnx_model(net))
    assert back.equal_weights(net)
    assert back.input_names == net.input_names and back.output_units == "px"


def test_save_matlab_json_round_trip(tmp_path):
    net = load_matlab_json(FIXTURE_JSON)
    save_matlab_json(tmp_path / "n.json", net)
    again = load_matlab_json(tmp_path / "n.json")
    assert again.equal_weights(net) and again.output_names == net.output_names


# ------------------------------------------------------------------ garbage
@pytest.mark.parametrize("mutate, message", [
    (lambda d: d.pop("b2"), "missing key 'b2'"),
    (lambda d: d["input"].pop("gain"), "missing key 'input.gain'"),
    (lambda d: d.pop("output"), "missing key 'output.xoffset'"),
    (lambda d: d.__setitem__("b1", d["b1"][:9]), "b1 has 9 entries, expected 10"),
    (lambda d: d["IW1_1"][3].pop(), "rows of different lengths"),
    (lambda d: d.__setitem__("LW2_1", [r[:9] for r in d["LW2_1"]]), "LW2_1 is 12 x 9, expected"),
    (lambda d: d["input"].__setitem__("xoffset", d["input"]["xoffset"][:15]), "input.xoffset has 15 entries"),
    (lambda d: d["output"].__setitem__("gain", [0.0] * 12), "output.gain contains 0"),
    (lambda d: d["b2"].__setitem__(0, "x"), "b2 must be a list of numbers"),
    (lambda d: d["input"].__setitem__("ymin", None), "input.ymin must be a finite number"),
    (lambda d: d.__setitem__("IW1_1", 3), "IW1_1 must be a list of rows"),
    (lambda d: d.__setitem__("input_names", ["a"]), "input_names must be a list of 16 strings"),
])
def test_malformed_json_gives_clear_errors(tmp_path, net_json, mutate, message):
    d = json.loads(json.dumps(net_json))
    mutate(d)
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(d))
    with pytest.raises(MatlabImportError) as exc:
        load_matlab_json(p)
    assert message in str(exc.value)
    assert str(p) in str(exc.value)


def test_json_with_nan_missing_file_and_not_json(tmp_path, net_json):
    d = json.loads(json.dumps(net_json))
    d["IW1_1"][0][0] = float("nan")
    p = tmp_path / "nan.json"
    p.write_text(json.dumps(d))              # Python writes NaN, which json.loads accepts
    with pytest.raises(MatlabImportError, match="IW1_1 contains NaN"):
        load_matlab_json(p)
    with pytest.raises(MatlabImportError, match="not found"):
        load_matlab_json(tmp_path / "missing.json")
    t = tmp_path / "trunc.json"
    t.write_text(FIXTURE_JSON.read_text()[:500])
    with pytest.raises(MatlabImportError, match="invalid JSON at line"):
        load_matlab_json(t)
    (tmp_path / "list.json").write_text("[1, 2]")
    with pytest.raises(MatlabImportError, match="top level must be a JSON object"):
        load_matlab_json(tmp_path / "list.json")
    (tmp_path / "bin.json").write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(MatlabImportError, match="not a text"):
        load_matlab_json(tmp_path / "bin.json")
