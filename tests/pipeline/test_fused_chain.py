"""The fused chain over real Zenoh on loopback (multicast off): in one process a robot's source -> ffnn ->
shape (-> skin on its own thread) runs as direct calls of the cores, never subscribing to its own chain
keys, while every stream is still published and recorded (by a recorder on another session) with the
counts, sequence numbers and stamps a node-per-stage run gives, and with the bytes the cores give when
fed the recorded frames. No timing assertion: the latency targets live in `softtwin bench pipeline`."""

from __future__ import annotations

import time
from collections import defaultdict
from pathlib import Path

import pytest
from mcap.reader import make_reader

from softtwin import keys, msgs
from softtwin.bus.session import BusConfig
from softtwin.pipeline.runner import Pipeline, PipelineConfig, make_core, stage_summary
from softtwin.profiles import load_profile
from softtwin.record.recorder import Recorder, RecorderConfig
from softtwin.record.writer import WriterConfig

PROFILE = load_profile("bellows-finger")
ROBOT = "fz1"


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    from softtwin.pipeline.model_setup import ensure_model

    path, _card = ensure_model(PROFILE, tmp_path_factory.mktemp("model") / "m.onnx", n=300, say=lambda m: None)
    return path


class CountingSession:
    """A Zenoh session that remembers the key expression of every subscriber declared on it."""

    def __init__(self, session) -> None:
        self._session = session
        self.subscribed: list[str] = []

    def declare_subscriber(self, key_expr, *args, **kwargs):
        self.subscribed.append(str(key_expr))
        return self._session.declare_subscriber(key_expr, *args, **kwargs)

    def __getattr__(self, name):
        return getattr(self._session, name)


def wait_for(pred, timeout_s: float = 20.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.02)
    return pred()


def recorded(path: Path) -> dict[str, list[tuple[int, bytes]]]:
    """Topic -> [(sequence, payload)] in log-time order."""
    out: dict[str, list[tuple[int, bytes]]] = defaultdict(list)
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages():
            out[channel.topic].append((message.sequence, message.data))
    return out


def stamps(rows, registry, stream) -> list[int]:
    return [msgs.header_ns(registry.decode(keys.stream(stream).type_name, data)) for _seq, data in rows]


@pytest.mark.parametrize("vertices", [1000, 40_000], ids=["skin on the chain's thread", "skin on its own thread"])
def test_one_process_run_records_every_stream_and_never_subscribes_to_itself(zenoh_pair, registry, model, tmp_path,
                                                                              vertices):
    from softtwin.pipeline.fused import ChainStage, OwnThreadStage

    a, b, _ = zenoh_pair
    counting = CountingSession(a)
    out = tmp_path / "fused.mcap"
    recorder = Recorder(b, RecorderConfig(writer=WriterConfig(output=out), keyexprs=(keys.robot_keys(ROBOT),)),
                        registry)
    config = PipelineConfig(source="sim", model_path=model, mesh_vertices=vertices, mesh_rate_hz=30.0, camera_fps=0.0,
                            rate_hz=50.0, stages=("ffnn", "shape", "skin"), seed=2)
    pipeline = Pipeline(counting, PROFILE, ROBOT, registry, config)
    try:
        assert pipeline.nodes == [] and pipeline.chain.names == ("ffnn", "shape", "skin")
        assert pipeline.cores["skin"].heavy == (vertices > 20_000)
        assert isinstance(pipeline.stages[2], OwnThreadStage if vertices > 20_000 else ChainStage)
        assert counting.subscribed == [], "the process subscribed to its own keys"
        assert pipeline.chain.subscribed == ()
        sensor_pub = pipeline.source._pubs["sensors/raw"]
        assert wait_for(lambda: sensor_pub.matched), "the recorder never matched"
        time.sleep(0.3)
        source = pipeline.source
        pipeline.start()
        assert wait_for(lambda: pipeline.stages[1].counters.out_count >= 60)
        pipeline.stop_source()   # its thread has ended, and so has the chain on it
        assert wait_for(pipeline.idle)
        source_counters = source.counters.run_summary()
        summary = {st.spec.name: stage_summary(st) for st in pipeline.stages}
    finally:
        pipeline.close()
    assert wait_for(lambda: recorder.status()["written"] >= summary["shape"]["out"] * 3)
    time.sleep(0.5)
    recorder.stop()
    assert counting.subscribed == []

    rows = recorded(out)
    key = f"softtwin/{ROBOT}/"
    ffnn, shape, skin = summary["ffnn"], summary["shape"], summary["skin"]
    # every stage's stream, with the counts of the stages that published it
    assert len(rows[key + "sensors/raw"]) == source_counters["out"] == ffnn["in"]
    assert len(rows[key + "markers"]) == ffnn["out"] == shape["in"] > 50
    assert len(rows[key + "spline"]) == len(rows[key + "armature"]) == shape["out"] == skin["in"]
    assert len(rows[key + "mesh"]) == skin["out"] > 0
    assert all(s["decode_errors"] == s["step_errors"] == 0 for s in summary.values()), summary
    assert ffnn["dropped"] == shape["dropped"] == 0
    for stage in ("ffnn", "shape", "skin"):
        assert rows.get(key + f"diag/{stage}"), f"no diagnostics of {stage}"
    # a sequence number per key, from 0, no gap
    for stream in ("sensors/raw", "markers", "spline", "armature", "mesh"):
        assert [seq for seq, _ in rows[key + stream]] == list(range(len(rows[key + stream]))), stream
    # the sensor stamp through the chain
    sensors = stamps(rows[key + "sensors/raw"], registry, "sensors/raw")
    by = {s: stamps(rows[key + s], registry, s) for s in ("markers", "spline", "armature", "mesh")}
    assert set(by["markers"]) == set(by["spline"]) == set(by["armature"]) <= set(sensors)
    assert set(by["mesh"]) <= set(by["armature"])
    # the chain's latency (sensor -> armature published) counted once per armature
    assert pipeline.chain.latency_summary()["n"] == shape["out"]

    # the recorded outputs are, byte for byte, what the cores give on the recorded frames
    cores = {name: make_core(name, PROFILE, config, ROBOT) for name in ("ffnn", "shape", "skin")}
    want: dict[str, dict[int, bytes]] = defaultdict(dict)
    for _seq, data in rows[key + "sensors/raw"]:
        markers = cores["ffnn"].step(registry.decode(msgs.SENSOR_FRAME, data))
        if markers is None:
            continue
        want["markers"][msgs.header_ns(markers)] = registry.encode(msgs.MARKER_SET, markers)
        shaped = cores["shape"].step(markers)
        if shaped is None:
            continue
        for stream, message in shaped.items():
            want[stream][msgs.header_ns(message)] = registry.encode(keys.stream(stream).type_name, message)
        mesh = cores["skin"].step(shaped["armature"])
        if mesh is not None:
            want["mesh"][msgs.header_ns(mesh)] = registry.encode(msgs.MESH_VERTICES, mesh)
    for stream in ("markers", "spline", "armature"):
        got = dict(zip(by[stream], (data for _seq, data in rows[key + stream])))
        assert got == want[stream], stream
    got_mesh = dict(zip(by["mesh"], (data for _seq, data in rows[key + "mesh"])))
    assert all(got_mesh[s] == want["mesh"][s] for s in got_mesh)
    # the skin thread's bounded queue: every admitted pose was skinned or counted as dropped
    assert len(got_mesh) + skin["dropped"] == len(want["mesh"])


def test_chain_without_a_source_subscribes_once_and_stage_processes_stay_nodes(zenoh_pair, registry, model):
    a, b, _ = zenoh_pair
    config = PipelineConfig(source="none", model_path=model, stages=("ffnn", "shape"))
    fused = CountingSession(a)
    pipeline = Pipeline(fused, PROFILE, ROBOT, registry, config)
    try:
        assert pipeline.nodes == [] and pipeline.chain.subscribed == ("sensors/raw",)
        assert fused.subscribed == [keys.data_key(ROBOT, "sensors/raw")], "one subscription, the chain's input"
    finally:
        pipeline.close()
    nodes = CountingSession(a)
    pipeline = Pipeline(nodes, PROFILE, ROBOT, registry, config, fused=False)  # what `softtwin stage` runs
    try:
        assert pipeline.chain is None and [n.spec.name for n in pipeline.nodes] == ["ffnn", "shape"]
        assert nodes.subscribed == [keys.data_key(ROBOT, "sensors/raw"), keys.data_key(ROBOT, "markers")]
    finally:
        pipeline.close()


def test_demo_records_every_stage_stream_with_the_stage_counts(model, tmp_path):
    from softtwin.pipeline.demo import DemoConfig, format_summary, run_demo_session

    out = tmp_path / "demo.mcap"
    config = PipelineConfig(source="sim", model_path=model, mesh_vertices=2000, camera_fps=30.0,
                            stages=("ffnn", "shape", "skin", "footage", "viz"))
    summary = run_demo_session(PROFILE, "fzdemo", config, DemoConfig(duration_s=3.0, output=out),
                               BusConfig(multicast=False), {}, say=lambda m: None)
    stages = {s["stage"]: s for s in summary["stages"]}
    fused = summary["fused"]
    assert fused["stages"] == ["ffnn", "shape", "skin"] and fused["stage"] == "shape"
    assert fused["n"] == stages["shape"]["out"] > 0 and fused["p99_us"] >= fused["p50_us"] > 0
    assert "sensor -> armature published (fused chain ffnn -> shape -> skin" in format_summary(summary)
    rows = recorded(out)
    key = "softtwin/fzdemo/"
    assert len(rows[key + "sensors/raw"]) == stages["source"]["out"] == stages["ffnn"]["in"]
    assert len(rows[key + "markers"]) == stages["ffnn"]["out"] == stages["shape"]["in"]
    assert len(rows[key + "spline"]) == len(rows[key + "armature"]) == stages["shape"]["out"]
    assert len(rows[key + "mesh"]) == stages["skin"]["out"] > 0
    assert len(rows[key + "footage/markers"]) == stages["footage"]["out"] > 0
    assert len(rows[key + "camera/image"]) == stages["footage"]["in"]
    assert len(rows[key + "viz/markers"]) == len(rows[key + "viz/tf"]) == stages["viz"]["out"] > 0
    assert len(rows[key + "truth/armature"]) == len(rows[key + "truth/markers"]) == stages["source"]["out"]
    assert summary["recording"]["dropped"] == 0
