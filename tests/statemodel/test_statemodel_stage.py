"""The live `state` stage: ONNX Runtime only, state kept between samples, reset on a counter gap,
garbage counted and skipped; the runtime's model checks; the core in a StageNode over real Zenoh."""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import sm_models  # noqa: E402

from softtwin import keys, msgs  # noqa: E402
from softtwin.bus.node import StageNode, StageSpec  # noqa: E402
from softtwin.model.runtime import ModelLoadError  # noqa: E402
from softtwin.statemodel.runtime import StateModelRuntime  # noqa: E402
from softtwin.statemodel.stage import StateConfig, StateCore  # noqa: E402

T0 = 1_780_000_000_000_000_000
CHANNELS = ["board_time", "pressure", "strain", "valve_duty", "reference"]


@pytest.fixture(scope="module")
def weights():
    return sm_models.lstm_weights(hidden=8, seed=4)


@pytest.fixture
def model_file(tmp_path, weights):
    path = tmp_path / "state.onnx"
    path.write_bytes(sm_models.lstm_model_bytes(weights, usual_index_step=100))
    return path


def inputs(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(0, 2, n), rng.uniform(1, 2.5, n)])


def frame(i: int, x, index: int | None = None, names=CHANNELS, values=None) -> dict:
    if values is None:
        values = np.array([i * 0.1, x[0], x[1], 0.3, 1.0])
    return {"header": msgs.header(T0 + i * 100_000_000, "station"), "source": "station:emulated",
            "sample_index": 100 * i if index is None else index, "channel_names": names,
            "units": ["s", "bar", "V", "1", "bar"][:len(names)], "values": np.asarray(values, dtype=np.float64)}


def test_runtime_steps_like_the_numpy_lstm_and_resets(weights, model_file):
    rt = StateModelRuntime(model_file)
    assert (rt.kind, rt.hidden, rt.input_names, rt.usual_index_step) == ("lstm", 8, ("pressure", "strain"), 100)
    x = inputs(60)
    ref = sm_models.numpy_lstm(weights, x)
    got = rt.run_sequence(x)
    assert np.max(np.abs(got - ref)) < 1e-5
    assert np.std(ref) > 1e-3, "the reference must depend on its inputs for the test to mean something"
    # the state matters: the same input after a history differs from it after a reset
    rt.reset()
    assert abs(rt.step(x[30]) - ref[30]) > 1e-4
    assert np.allclose(rt.run_sequence(x[:10]), ref[:10], atol=1e-5)


def test_stage_keeps_state_and_propagates_the_stamp(weights, model_file):
    core = StateCore(StateConfig(model_file))
    x = inputs(40, seed=1)
    ref = sm_models.numpy_lstm(weights, x)
    outs = [core.step(frame(i, xi)) for i, xi in enumerate(x)]
    assert all(o is not None for o in outs)
    k = np.array([o["curvature_per_mm"] for o in outs])
    assert np.max(np.abs(k - ref)) < 1e-5
    o = outs[7]
    assert msgs.stamp_to_ns(o["header"]["stamp"]) == T0 + 7 * 100_000_000
    assert o["source"] == "lstm" and o["status"] == 0 and o["radius_mm"] == pytest.approx(1 / o["curvature_per_mm"])
    assert core.counters.out == 40 and core.counters.resets == 0
    # the message encodes as the radius stream's Curvature
    reg = msgs.SchemaRegistry.default()
    back = reg.decode(msgs.CURVATURE, reg.encode(keys.stream("radius").type_name, o))
    assert back["curvature_per_mm"] == pytest.approx(o["curvature_per_mm"])


def test_stage_resets_on_a_gap_in_the_sample_counter(weights, model_file):
    core = StateCore(StateConfig(model_file))
    x = inputs(30, seed=2)
    first = [core.step(frame(i, x[i]))["curvature_per_mm"] for i in range(8)]
    # two samples lost (counter +300 where +100 is usual): the state is carried on
    first += [core.step(frame(i, x[i]))["curvature_per_mm"] for i in range(10, 15)]
    assert core.counters.resets == 0
    # samples 15-21 lost: the counter jumps by 800 -> a fresh state
    after = [core.step(frame(i, x[i]))["curvature_per_mm"] for i in range(22, 30)]
    assert core.counters.resets == 1
    kept = np.r_[x[:8], x[10:15]]
    assert np.max(np.abs(np.array(first) - sm_models.numpy_lstm(weights, kept))) < 1e-5
    assert np.max(np.abs(np.array(after) - sm_models.numpy_lstm(weights, x[22:30]))) < 1e-5
    # jitter of the board counter around its usual step is not a gap; a counter going back is
    core2 = StateCore(StateConfig(model_file))
    for i, idx in enumerate((0, 98, 203, 301)):
        core2.step(frame(i, x[i], index=idx))
    assert core2.counters.resets == 0
    core2.step(frame(4, x[4], index=5))
    assert core2.counters.resets == 1


def test_after_a_reset_the_state_is_warmed_up_on_the_first_sample(tmp_path, weights):
    path = tmp_path / "warm.onnx"
    path.write_bytes(sm_models.lstm_model_bytes(weights, warmup_steps=6))
    rt = StateModelRuntime(path)
    x = inputs(10, seed=8)
    warm = np.r_[np.repeat(x[:1], 6, axis=0), x]
    ref = sm_models.numpy_lstm(weights, warm)[6:]
    assert np.max(np.abs(rt.run_sequence(x) - ref)) < 1e-5
    assert np.max(np.abs(ref - sm_models.numpy_lstm(weights, x))) > 1e-4  # warm-up changes the start


def test_garbage_frames_are_counted_skipped_and_leave_the_state_alone(weights, model_file):
    core = StateCore(StateConfig(model_file))
    x = inputs(12, seed=3)
    ref = sm_models.numpy_lstm(weights, x)
    got = []
    for i in range(12):
        if i == 3:
            assert core.step(frame(i, (np.nan, 1.0), index=100 * i - 50)) is None
        if i == 5:
            assert core.step(frame(i, x[i], index=100 * i - 50, names=["board_time", "strain"],
                                   values=[0.5, 1.2])) is None
        if i == 7:
            assert core.step(frame(i, x[i], index=100 * i - 50, values=[1.0, 2.0])) is None
        if i == 9:
            assert core.step(frame(i, (1.0, np.inf), index=100 * i - 50)) is None
        got.append(core.step(frame(i, x[i]))["curvature_per_mm"])
    c = core.counters.as_dict()
    assert (c["non_finite"], c["missing_channels"], c["wrong_size"], c["out"], c["resets"]) == (2, 1, 1, 12, 0), c
    assert np.max(np.abs(np.array(got) - ref)) < 1e-5


def test_reordered_channels_are_found_by_name(weights, model_file):
    core = StateCore(StateConfig(model_file))
    x = inputs(5, seed=5)
    names = ["strain", "reference", "pressure"]
    got = [core.step(frame(i, None, names=names, values=[xi[1], 0.0, xi[0]]))["curvature_per_mm"]
           for i, xi in enumerate(x)]
    assert np.max(np.abs(np.array(got) - sm_models.numpy_lstm(weights, x))) < 1e-5


def test_tiny_curvature_is_straight_not_a_huge_radius(tmp_path, weights):
    w = dict(weights, head_w=np.zeros_like(weights["head_w"]), head_b=np.array([2e-5], dtype=np.float32))
    path = tmp_path / "flat.onnx"
    path.write_bytes(sm_models.lstm_model_bytes(w))
    out = StateCore(StateConfig(path)).step(frame(0, (1.0, 1.5)))
    assert (out["status"], out["radius_mm"], out["curvature_per_mm"]) == (2, 0.0, 0.0)
    out = StateCore(StateConfig(path, straight_below_per_mm=1e-5)).step(frame(0, (1.0, 1.5)))
    assert out["status"] == 0 and out["radius_mm"] == pytest.approx(1 / 2e-5, rel=1e-4)


def test_a_feed_forward_model_runs_stateless_as_source_ffnn(tmp_path):
    path = tmp_path / "state.ffnn.onnx"
    path.write_bytes(sm_models.ffnn_model_bytes())
    core = StateCore(StateConfig(path))
    a = core.step(frame(0, (1.0, 1.5)))
    b = core.step(frame(1, (1.0, 1.5)))
    assert a["source"] == "ffnn" and a["curvature_per_mm"] == b["curvature_per_mm"]


def test_model_files_that_do_not_fit_are_refused_clearly(tmp_path, weights):
    import onnx

    mislabelled = onnx.load_from_string(sm_models.ffnn_model_bytes())
    next(p for p in mislabelled.metadata_props if p.key == "kind").value = "lstm"
    cases = {
        "mislabelled.onnx": mislabelled.SerializeToString(),
        "missing.onnx": None,
        "empty.onnx": b"",
        "junk.onnx": b"\x08\x07 not a protobuf at all \xff" * 20,
        "other.onnx": sm_models.lstm_model_bytes(weights, fmt="softtwin.model-card/1"),
    }
    messages = {}
    for name, data in cases.items():
        path = tmp_path / name
        if data is not None:
            path.write_bytes(data)
        with pytest.raises(ModelLoadError) as exc:
            StateModelRuntime(path)
        messages[name] = str(exc.value)
    assert "not found" in messages["missing.onnx"]
    assert "needs inputs ['x', 'h', 'c']" in messages["mislabelled.onnx"]
    assert "empty" in messages["empty.onnx"]
    assert "not a valid ONNX model" in messages["junk.onnx"]
    assert "not a softtwin state model" in messages["other.onnx"] and "train-lstm" in messages["other.onnx"]
    with pytest.raises(ModelLoadError, match="is not a file"):
        StateModelRuntime(tmp_path)
    with pytest.raises(ValueError):
        StateConfig(tmp_path / "x.onnx", straight_below_per_mm=-1.0)


class _Collector:
    def __init__(self, session, key: str, reg) -> None:
        self.messages: list[dict] = []
        self._cv = threading.Condition()
        self._reg = reg
        self._sub = session.declare_subscriber(key, self._on)

    def _on(self, sample) -> None:
        with self._cv:
            self.messages.append(self._reg.decode(msgs.CURVATURE, sample.payload.to_bytes()))
            self._cv.notify_all()

    def wait_for(self, n: int, timeout: float = 10.0) -> list[dict]:
        with self._cv:
            self._cv.wait_for(lambda: len(self.messages) >= n, timeout)
            return list(self.messages)


def test_state_stage_over_zenoh_publishes_radius(zenoh_pair, weights, model_file):
    import zenoh

    a, b, _ = zenoh_pair
    reg = msgs.SchemaRegistry.default()
    robot = "flex1"
    node = StageNode(a, StageSpec("state", "sensors/raw", ("radius",)), StateCore(StateConfig(model_file)), robot, reg)
    try:
        got = _Collector(b, keys.data_key(robot, "radius"), reg)
        pub = b.declare_publisher(keys.data_key(robot, "sensors/raw"),
                                  encoding=zenoh.Encoding(msgs.zenoh_encoding(msgs.SENSOR_FRAME)),
                                  congestion_control=zenoh.CongestionControl.BLOCK)
        deadline = time.monotonic() + 10
        while not pub.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.02)
        x = inputs(20, seed=6)
        for i, xi in enumerate(x):
            pub.put(reg.encode(msgs.SENSOR_FRAME, frame(i, xi)))
            if i == 10:
                pub.put(b"\x00 garbage, not CDR")
        out = got.wait_for(20)
        assert len(out) == 20
        k = np.array([m["curvature_per_mm"] for m in out])
        assert np.max(np.abs(k - sm_models.numpy_lstm(weights, x))) < 1e-5
        assert [msgs.stamp_to_ns(m["header"]["stamp"]) for m in out] == [T0 + i * 100_000_000 for i in range(20)]
        assert node.counters.decode_error_count == 1
    finally:
        node.close()
