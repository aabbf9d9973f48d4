"""flex-finger with a state model: sensors/raw -> state (ONNX) -> radius -> arc -> armature -> mesh,
the runner's stages on one real Zenoh session pair (loopback, multicast off). The model is a
feed-forward ONNX graph with known weights built with `onnx.helper`, so the curvature is known."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest
from onnx import TensorProto, helper, numpy_helper

from softtwin import keys, msgs
from softtwin.bus.ports import free_port
from softtwin.bus.publisher import StreamPublisher
from softtwin.bus.session import BusConfig, open_session
from softtwin.pipeline.runner import Pipeline, PipelineConfig, default_stages, stage_specs
from softtwin.profiles import load_profile
from softtwin.shape.constant_curvature import CURVATURE_PARAMETER
from softtwin.statemodel.export import MODEL_FORMAT

PROFILE = load_profile("flex-finger")
ROBOT = "flexstate"
W, B = (0.01, 0.002), 0.001          # curvature (1/mm) = 0.01 * pressure (bar) + 0.002 * strain (V) + 0.001


def ffnn_model(path):
    graph = helper.make_graph(
        [helper.make_node("Gemm", ["x", "w", "b"], ["curvature"], transB=1)], "ffnn_step",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 2])],
        [helper.make_tensor_value_info("curvature", TensorProto.FLOAT, [1, 1])],
        [numpy_helper.from_array(np.array([W], dtype=np.float32), "w"),
         numpy_helper.from_array(np.array([B], dtype=np.float32), "b")])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    for k, v in {"format": MODEL_FORMAT, "kind": "ffnn", "input_names": json.dumps(["pressure", "strain"]),
                 "input_units": json.dumps(["bar", "V"]), "usual_index_step": "1"}.items():
        e = model.metadata_props.add()
        e.key, e.value = k, v
    path.write_bytes(model.SerializeToString())
    return path


def frame(i: int, pressure: float, strain: float) -> dict:
    return {"header": msgs.header(1_850_000_000_000_000_000 + i * 100_000_000, "base"), "source": "test",
            "sample_index": i, "channel_names": PROFILE.sensors.channel_names, "units": list(PROFILE.sensors.units),
            "values": np.array([0.1 * i, pressure, strain, 0.3, pressure])}


@pytest.fixture()
def sessions():
    ep = f"tcp/127.0.0.1:{free_port()}"
    a = open_session(BusConfig(listen=(ep,), multicast=False))
    b = open_session(BusConfig(connect=(ep,), listen=(), multicast=False))
    yield a, b
    b.close()
    a.close()


def collect(session, reg, streams):
    got = {s: [] for s in streams}
    lock = threading.Lock()

    def cb(stream):
        t = keys.stream(stream).type_name

        def on(sample):
            with lock:
                got[stream].append(reg.decode(t, sample.payload.to_bytes()))
        return on
    subs = [session.declare_subscriber(keys.data_key(ROBOT, s), cb(s)) for s in streams]
    return got, subs


def test_state_model_drives_the_armature(sessions, tmp_path):
    a, b = sessions
    reg = msgs.SchemaRegistry.default()
    config = PipelineConfig(source="none", model_path=ffnn_model(tmp_path / "state.onnx"), mesh_vertices=1000)
    assert default_stages(PROFILE, config)[-1] == "viz"
    stages = tuple(s for s in default_stages(PROFILE, config) if s not in ("curvature", "viz"))
    assert stages == ("state", "arc", "skin") and stage_specs(PROFILE, config)["arc"].input_stream == "radius"
    pipeline = Pipeline(a, PROFILE, ROBOT, reg, PipelineConfig(**{**config.__dict__, "stages": stages}))
    got, subs = collect(b, reg, ("radius", "armature", "mesh"))
    pub = StreamPublisher(b, keys.data_key(ROBOT, "sensors/raw"), msgs.SENSOR_FRAME, reg)
    try:
        deadline = time.monotonic() + 20
        while not pub.matched and time.monotonic() < deadline:
            time.sleep(0.02)
        inputs = [(0.0, 0.0), (0.5, 1.2), (1.0, 2.0), (1.4, 2.6)]
        for i, (p, s) in enumerate(inputs):
            pub.put(frame(i, p, s))
        while time.monotonic() < deadline and len(got["armature"]) < len(inputs):
            time.sleep(0.05)
        bad = frame(99, 1.0, 2.0)
        bad["values"] = np.array([1.0, np.nan, 2.0, 0.3, 1.0])
        pub.put(bad)
        time.sleep(0.3)
    finally:
        for sub in subs:
            sub.undeclare()
        pub.close()
        pipeline.close()
    assert len(got["armature"]) == len(inputs) == len(got["radius"])
    for (p, s), radius, arm in zip(inputs, got["radius"], got["armature"]):
        k = W[0] * p + W[1] * s + B
        assert radius["source"] == "ffnn" and radius["curvature_per_mm"] == pytest.approx(k, rel=1e-6)
        assert arm["header"]["stamp"] == radius["header"]["stamp"]
        params = dict(zip(arm["parameter_names"], np.asarray(arm["parameters"])))
        assert params[CURVATURE_PARAMETER] == pytest.approx(k, rel=1e-6)
    assert pipeline.cores["state"].counters.non_finite == 1          # the NaN frame, counted, no output
    assert len(got["mesh"]) >= 1


def test_camera_radius_override_ignores_the_model(tmp_path):
    config = PipelineConfig(source="none", model_path=ffnn_model(tmp_path / "state.onnx"),
                            curvature_input="camera/radius")
    assert stage_specs(PROFILE, config)["arc"].input_stream == "camera/radius"
    assert stage_specs(PROFILE, PipelineConfig(source="none"))["arc"].input_stream == "camera/radius"
    with pytest.raises(ValueError, match="the arc stage reads radius or camera/radius"):
        PipelineConfig(curvature_input="markers")
    with pytest.raises(ValueError, match="unknown stage"):
        PipelineConfig(stages=("arc", "bend"))
