"""NetworkRuntime: single-sample and batch paths, IO binding, clear errors for bad model files."""

from __future__ import annotations

import numpy as np
import onnx
import pytest
from model_helpers import FIXTURE_JSON, input_ranges

from softtwin.model.matlab_import import load_matlab_json
from softtwin.model.network import MinMaxScaling, MlpNetwork
from softtwin.model.onnx_export import export_onnx
from softtwin.model.runtime import ModelLoadError, NetworkRuntime
from softtwin.profiles.profile import load_profile
from softtwin_bench.network import format_network_bench, run_network_bench


@pytest.fixture(scope="module")
def ref_model(tmp_path_factory):
    net = load_matlab_json(FIXTURE_JSON)
    path = tmp_path_factory.mktemp("rt") / "ref.onnx"
    export_onnx(net, path)
    return net, path


def test_single_and_batch_paths_match_numpy(ref_model, net_json):
    net, path = ref_model
    x = np.random.default_rng(0).uniform(*input_ranges(net_json).T, size=(300, 16))
    ref = net.forward(x)
    for io_binding in (True, False):
        rt = NetworkRuntime(path, n_inputs=16, n_outputs=12, io_binding=io_binding)
        assert (rt.n_in, rt.n_out, rt.dtype) == (16, 12, np.float64)
        outs = [rt.run_one(x[i]) for i in range(20)]
        for i, o in enumerate(outs):          # every call returns its own array (no aliasing of the buffer)
            np.testing.assert_allclose(o, ref[i], rtol=1e-9, atol=1e-9)
        buf = np.empty(12)
        assert rt.run_one(x[5], out=buf) is buf
        np.testing.assert_allclose(buf, ref[5], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(rt.run_batch(x), ref, rtol=1e-9, atol=1e-9)        # batch session (> 64 rows)
        np.testing.assert_allclose(rt.run_batch(x[:3]), ref[:3], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(rt(x[7]), ref[7], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(rt.run_one(list(x[8])), ref[8], rtol=1e-9, atol=1e-9)
    assert rt.input_names[0] == "s0.r" and rt.output_names[0] == "m1.x"
    assert rt.input_units == "counts" and rt.output_units == "px"
    with pytest.raises(ValueError, match="expected 16 inputs"):
        rt.run_one(np.zeros(15))
    with pytest.raises(ValueError, match=r"\(N, 16\)"):
        rt.run_batch(np.zeros((4, 3)))


def test_profile_check(ref_model, tmp_path):
    _, path = ref_model
    profile = load_profile("bellows-finger")
    NetworkRuntime(path, profile=profile)
    rng = np.random.default_rng(0)
    small = MlpNetwork(MinMaxScaling(np.zeros(5), np.ones(5)), rng.normal(size=(3, 5)), np.zeros(3),
                       rng.normal(size=(2, 3)), np.zeros(2), MinMaxScaling(np.zeros(2), np.ones(2)))
    export_onnx(small, tmp_path / "small.onnx")
    with pytest.raises(ModelLoadError, match="takes 5 inputs, profile 'bellows-finger' has 16 sensor channels"):
        NetworkRuntime(tmp_path / "small.onnx", profile=profile)
    with pytest.raises(ModelLoadError, match="gives 2 outputs, 12 expected"):
        NetworkRuntime(tmp_path / "small.onnx", n_outputs=12)


def test_missing_corrupt_and_truncated_models(ref_model, tmp_path):
    _, path = ref_model
    with pytest.raises(ModelLoadError, match="not found"):
        NetworkRuntime(tmp_path / "nope.onnx")
    data = path.read_bytes()
    (tmp_path / "trunc.onnx").write_bytes(data[: len(data) // 2])
    with pytest.raises(ModelLoadError, match="not a valid ONNX model"):
        NetworkRuntime(tmp_path / "trunc.onnx")
    (tmp_path / "garbage.onnx").write_bytes(b"this is not protobuf \x00\xff" * 10)
    with pytest.raises(ModelLoadError, match="not a valid ONNX model"):
        NetworkRuntime(tmp_path / "garbage.onnx")
    (tmp_path / "empty.onnx").write_bytes(b"")
    with pytest.raises(ModelLoadError, match="empty file"):
        NetworkRuntime(tmp_path / "empty.onnx")
    with pytest.raises(ModelLoadError, match="not a file"):
        NetworkRuntime(tmp_path)
    # a valid ONNX model that is not a [N, n] -> [N, m] network
    m = onnx.helper.make_model(onnx.helper.make_graph(
        [onnx.helper.make_node("Identity", ["a"], ["b"])], "g",
        [onnx.helper.make_tensor_value_info("a", onnx.TensorProto.DOUBLE, [2, 3, 4])],
        [onnx.helper.make_tensor_value_info("b", onnx.TensorProto.DOUBLE, [2, 3, 4])]),
        opset_imports=[onnx.helper.make_opsetid("", 17)])
    m.ir_version = 8
    (tmp_path / "odd.onnx").write_bytes(m.SerializeToString())
    with pytest.raises(ModelLoadError, match="input must be"):
        NetworkRuntime(tmp_path / "odd.onnx")


def test_model_from_bytes(ref_model):
    net, path = ref_model
    rt = NetworkRuntime(path.read_bytes())
    x = net.input_scaling.ranges().mean(axis=1)
    np.testing.assert_allclose(rt.run_one(x), net.forward(x), rtol=1e-9, atol=1e-9)


def test_network_bench_reports_figures():
    r = run_network_bench(calls=200, rounds=3, batch=5000, batch_rounds=2)
    for key in ("numpy_single_us", "ort_run_single_us", "ort_iobinding_single_us", "ort_batch_samples_per_s"):
        assert r[key] > 0
    assert "ORT IO binding" in format_network_bench(r)
    assert r["ratio_to_bare"] == r["ort_iobinding_single_us"] / r["bare_ort_run_single_us"] > 0
    assert "bare library" in format_network_bench(r)
