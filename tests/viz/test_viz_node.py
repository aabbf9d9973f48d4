"""The viz stage node over real Zenoh on loopback (multicast off): the runner's wiring, the latched
topology asked for at start, and undecodable payloads on its input and on a side input."""

from __future__ import annotations

import threading
import time

import numpy as np
from viz_helpers import bent_markers

from softtwin import keys, msgs
from softtwin.bus.publisher import StreamPublisher
from softtwin.pipeline.runner import VIZ_SPEC, Pipeline, PipelineConfig, default_stages, stage_specs
from softtwin.profiles import load_profile

PROFILE = load_profile("bellows-finger")
ROBOT = "vz1"


def wait_for(pred, timeout_s: float = 20.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.02)
    return pred()


def test_viz_is_a_default_stage_of_both_rigs():
    assert "viz" in default_stages(PROFILE, PipelineConfig())
    flex = load_profile("flex-finger")
    assert "viz" in default_stages(flex, PipelineConfig())
    spec = VIZ_SPEC
    assert stage_specs(PROFILE, PipelineConfig())["viz"] is spec is stage_specs(flex, PipelineConfig())["viz"]
    assert spec.input_stream == "armature" and spec.output_streams == ("viz/markers", "viz/tf")
    assert "mesh/topology" in spec.side_inputs and not spec.in_receive_thread


def test_viz_node_on_the_bus_survives_garbage(zenoh_pair, registry):
    a, b, _ = zenoh_pair
    pipeline = Pipeline(a, PROFILE, ROBOT, registry,
                        PipelineConfig(source="none", mesh_vertices=1000, stages=("shape", "skin", "viz")))
    got: dict[str, list] = {"viz/markers": [], "viz/tf": []}
    lock = threading.Lock()

    def on(stream):
        def cb(sample):
            with lock:
                got[stream].append((str(sample.encoding), sample.payload.to_bytes()))
        return cb

    subs = [b.declare_subscriber(keys.data_key(ROBOT, s), on(s)) for s in got]
    markers = StreamPublisher(b, keys.data_key(ROBOT, "markers"), msgs.MARKER_SET, registry)
    armature = StreamPublisher(b, keys.data_key(ROBOT, "armature"), msgs.ARMATURE_POSE, registry)
    mesh = StreamPublisher(b, keys.data_key(ROBOT, "mesh"), msgs.MESH_VERTICES, registry)
    try:
        assert wait_for(lambda: markers.matched and armature.matched and mesh.matched)
        node = next(n for n in pipeline.nodes if n.spec.name == "viz")
        viz = pipeline.cores["viz"]
        assert wait_for(lambda: viz.decimation is not None), "the latched topology was not fetched"

        def publish(k0, n):
            for k in range(k0, k0 + n):
                markers.put({"header": msgs.header(1_760_000_000_000_000_000 + k * 10_000_000, "base"),
                             "source": "ffnn", "units": "mm", "dims": 2, "ids": np.arange(6, dtype=np.uint32),
                             "positions": bent_markers(PROFILE, k % 20)})
                time.sleep(0.005)

        publish(0, 40)
        assert wait_for(lambda: len(got["viz/markers"]) >= 8 and len(got["viz/tf"]) >= 8)
        armature.put_encoded(b"\x00\x01\x00\x00garbage")          # the driving input
        mesh.put_encoded(b"\x00\x01\x00\x00\xff\xff\xff\xff")      # a side input: absurd length
        assert wait_for(lambda: node.counters.decode_error_count == 2)
        before = len(got["viz/markers"])
        publish(40, 40)
        assert wait_for(lambda: len(got["viz/markers"]) >= before + 8), "the node stopped after garbage"
        with lock:
            enc, payload = got["viz/markers"][-1]
            tf_enc, tf_payload = got["viz/tf"][-1]
        assert enc == registry.zenoh_encoding(msgs.MARKER_ARRAY) and tf_enc == registry.zenoh_encoding(msgs.TF_MESSAGE)
        ma = registry.decode(msgs.MARKER_ARRAY, payload)
        assert {m["ns"] for m in ma["markers"]} >= {"mesh", "markers/predicted", "spline", "bones"}
        tf = registry.decode(msgs.TF_MESSAGE, tf_payload)
        assert tf["transforms"][0]["header"]["frame_id"] == f"{ROBOT}/base_link"
        assert node.counters.step_error_count == 0 and viz.rejected == 0
    finally:
        for s in subs:
            s.undeclare()
        for p in (markers, armature, mesh):
            p.close()
        pipeline.close()
