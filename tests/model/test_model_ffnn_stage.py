"""The ffnn stage core: SensorFrame -> MarkerSet through the real codec, drops counted."""

from __future__ import annotations

import numpy as np
import pytest
from model_helpers import FIXTURE_JSON

from softtwin import msgs
from softtwin.model.ffnn_stage import FfnnConfig, FfnnCore
from softtwin.model.matlab_import import load_matlab_json
from softtwin.model.onnx_export import export_onnx
from softtwin.model.outputs import ModelOutputs
from softtwin.model.runtime import ModelLoadError
from softtwin.profiles.profile import load_profile


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    """The 2018 weights declared as a model in mm (the stage's mechanics; pixel models: test_model_pixels)."""
    net = load_matlab_json(FIXTURE_JSON).with_names(output_units="mm")
    path = tmp_path_factory.mktemp("ffnn") / "ref.onnx"
    export_onnx(net, path, metadata=ModelOutputs().metadata())
    return net, path, load_profile("bellows-finger")


def _frame(profile, values, t_ns=1_700_000_000_123_456_789):
    return {"header": msgs.header(t_ns, "board0"), "source": "sim", "sample_index": 7,
            "channel_names": list(profile.sensors.channel_names), "units": ["count"] * len(values),
            "values": np.asarray(values, dtype=np.float64)}


def test_step_through_the_codec(setup):
    net, path, profile = setup
    reg = msgs.SchemaRegistry.default()
    core = FfnnCore(profile, model_path=path)
    x = net.input_scaling.ranges().mean(axis=1)
    frame = reg.decode(msgs.SENSOR_FRAME, reg.encode(msgs.SENSOR_FRAME, _frame(profile, x)))
    out = core.step(frame)
    assert out["header"]["stamp"] == frame["header"]["stamp"]          # acquisition stamp propagated
    assert out["units"] == "mm" and out["dims"] == 2 and list(out["ids"]) == list(range(6))
    np.testing.assert_allclose(out["positions"], net.forward(x), rtol=1e-9)
    back = reg.decode(msgs.MARKER_SET, reg.encode(msgs.MARKER_SET, out))
    np.testing.assert_allclose(back["positions"], out["positions"])
    assert core.counters.out == 1


def test_reorder_and_drops(setup):
    net, path, profile = setup
    core = FfnnCore(profile, model_path=path)
    x = net.input_scaling.ranges().mean(axis=1)
    ref = core.step(_frame(profile, x))["positions"]
    perm = np.random.default_rng(0).permutation(16)
    f = _frame(profile, x[perm])
    f["channel_names"] = [profile.sensors.channel_names[i] for i in perm]
    np.testing.assert_allclose(core.step(f)["positions"], ref, rtol=1e-12)
    assert core.counters.reordered == 1
    f = _frame(profile, x)
    f["channel_names"] = f["channel_names"][:-1] + ["s9.z"]
    assert core.step(f) is None and core.counters.missing_channels == 1
    assert core.step(_frame(profile, x[:15]) | {"channel_names": []}) is None
    assert core.counters.wrong_size == 1
    bad = x.copy()
    bad[3] = np.nan
    assert core.step(_frame(profile, bad)) is None and core.counters.non_finite == 1
    assert core.step(_frame(profile, x)) is not None                  # keeps going
    assert core.counters.as_dict()["frames"] == 6


def test_model_that_does_not_fit(setup, tmp_path):
    _, path, profile = setup
    cfg = FfnnConfig(model_path=path, channel_names=tuple(profile.sensors.channel_names),
                     marker_ids=tuple(range(4)), dims=2)
    with pytest.raises(ModelLoadError, match="gives 12 outputs, 8 expected"):
        FfnnCore(config=cfg)
    with pytest.raises(ModelLoadError, match="not found"):
        FfnnCore(profile, model_path=tmp_path / "none.onnx")
    with pytest.raises(TypeError):
        FfnnCore()
