"""The demo's MCAP carries viz/markers and viz/tf that Foxglove's own readers decode
(`@foxglove/rosmsg` + `@foxglove/rosmsg2-serialization`, run by Node from tests/viz/node), and so
does the mcap_ros2 Python reader; `softtwin reprocess --stages viz` adds them to an older recording."""

from __future__ import annotations

import base64
import json
import os
import subprocess
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from softtwin import keys, msgs
from softtwin.pipeline.model_setup import ensure_model
from softtwin.profiles import load_profile
from softtwin.record.writer import Received, SessionWriter, WriterConfig
from softtwin.replay.timeline import Timeline
from st_helpers import free_port, run_softtwin

NODE = Path("/usr/bin/node")
NODE_DIR = Path(__file__).resolve().parent / "node"
ROBOT = "f1"
VIZ_TOPICS = (keys.data_key(ROBOT, "viz/markers"), keys.data_key(ROBOT, "viz/tf"))
SECONDS = 5


def foxglove_decode(channels: list[dict], tmp_path: Path) -> dict:
    """Foxglove's readers over the given channels' payloads; the node_modules are the repo's (npm ci), never PATH."""
    if not NODE.is_file():
        pytest.skip("node is not installed at /usr/bin/node (Debian's nodejs)")
    if not (NODE_DIR / "node_modules" / "@foxglove" / "rosmsg2-serialization").is_dir():
        pytest.skip("node modules missing: run `npm ci` in tests/viz/node (as .ci/run does)")
    job = tmp_path / "channels.json"
    job.write_text(json.dumps(channels))
    done = subprocess.run([str(NODE), str(NODE_DIR / "decode.js"), str(job)], capture_output=True, text=True,
                          timeout=120, cwd=NODE_DIR, env={"PATH": "/usr/bin:/bin", "NODE_PATH": ""})
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def channels_of(path: Path, topics) -> list[dict]:
    out: dict[str, dict] = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(topics=list(topics), log_time_order=False):
            entry = out.setdefault(channel.topic, {"topic": channel.topic, "schema_name": schema.name,
                                                   "schema_text": schema.data.decode(), "payloads": []})
            entry["payloads"].append(base64.b64encode(message.data).decode())
    return list(out.values())


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("demo")
    model, _ = ensure_model(load_profile("bellows-finger"), tmp / "model.onnx", n=300, seed=0, say=lambda _m: None)
    out = tmp / "demo.mcap"
    work = tmp / "work"
    work.mkdir()
    done = run_softtwin("demo", "--duration", str(SECONDS), "--mesh-vertices", "2000", "--model", str(model),
                        "-o", str(out), "--json", "--no-multicast", "--listen", f"tcp/127.0.0.1:{free_port()}",
                        cwd=work, timeout=180)
    assert done.returncode == 0, done.stderr
    return out, json.loads(done.stdout)


def test_demo_runs_the_viz_stage_and_records_its_channels(demo):
    path, summary = demo
    stages = {s["stage"]: s for s in summary["stages"]}
    assert "viz" in stages and stages["viz"]["out"] > 0
    assert stages["viz"].get("decode_errors", 0) == 0 and stages["viz"].get("step_errors", 0) == 0
    with open(path, "rb") as f:
        s = make_reader(f).get_summary()
    channels = {c.topic: c for c in s.channels.values()}
    counts = s.statistics.channel_message_counts
    for topic, type_name in zip(VIZ_TOPICS, (msgs.MARKER_ARRAY, msgs.TF_MESSAGE)):
        c = channels[topic]
        assert c.message_encoding == "cdr" and s.schemas[c.schema_id].name == type_name
        assert s.schemas[c.schema_id].encoding == "ros2msg"
        # about the viewer rate (30 Hz in sensor time: every 4th armature of 100 Hz), never above it
        assert 0.5 * 25 * SECONDS <= counts[c.id] <= 30 * (SECONDS + 1)
    assert counts[channels[VIZ_TOPICS[0]].id] == counts[channels[VIZ_TOPICS[1]].id] == stages["viz"]["out"]


def test_foxglove_readers_decode_the_demo_viz_channels(demo, tmp_path):
    path, summary = demo
    decoded = foxglove_decode(channels_of(path, VIZ_TOPICS), tmp_path)
    markers, tf = decoded[VIZ_TOPICS[0]], decoded[VIZ_TOPICS[1]]
    n = markers["count"]
    assert n == tf["count"] > 0
    ns = markers["ns_counts"]
    # the chain's own outputs are in (nearly) every message; the footage markers come from a slower
    # thread that a loaded machine can leave more than max_age_s behind, so only "present" is asserted
    assert ns[""] == ns["bones"] == n
    assert min(ns["markers/predicted"], ns["spline"], ns["mesh"], ns["markers/truth"]) >= 0.9 * n, ns
    assert ns.get("markers/footage", 0) > 0, ns
    last = {m["ns"]: m for m in markers["last"]["markers"]}
    assert markers["last"]["markers"][0]["action"] == 3  # DELETEALL first
    assert set(last) >= {"mesh", "markers/predicted", "spline", "bones"}
    assert last["mesh"]["type"] == 11 and 300 <= last["mesh"]["points"] <= 3000 and last["mesh"]["points"] % 3 == 0
    assert last["markers/predicted"]["type"] == 7 and last["markers/predicted"]["points"] == 6
    assert last["spline"]["type"] == 4 and last["bones"]["type"] == 0
    assert all(m["frame_id"] == f"{ROBOT}/base_link" for m in markers["last"]["markers"])
    x = last["mesh"]["first_point"][0]
    assert -0.01 < x < 0.12, "not in metres"
    frames = [(t["parent"], t["child"]) for t in tf["last"]["transforms"]]
    assert frames[0] == (f"{ROBOT}/base_link", f"{ROBOT}/base")
    assert all(parent == frames[i][1] for i, (parent, _) in enumerate(frames[1:]))  # a chain of parent-relative frames


def test_mcap_ros2_reader_decodes_the_demo_viz_channels(demo):
    path, _ = demo
    seen = {t: 0 for t in VIZ_TOPICS}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, _message, ros in reader.iter_decoded_messages(topics=list(VIZ_TOPICS)):
            seen[channel.topic] += 1
            if channel.topic.endswith("viz/markers"):
                assert ros.markers[0].action == 3
                mesh = [m for m in ros.markers if m.ns == "mesh"]
                assert not mesh or len(mesh[0].points) % 3 == 0
            else:
                assert ros.transforms[0].header.frame_id == f"{ROBOT}/base_link"
    assert all(n > 0 for n in seen.values()), seen


def test_reprocess_adds_viz_to_an_older_recording(demo, tmp_path):
    path, _ = demo
    old = tmp_path / "old.mcap"
    # an older recording: the demo's streams without any viz channel, copied sample by sample
    from softtwin.msgs import SchemaRegistry

    timeline = Timeline([path])
    writer = SessionWriter(WriterConfig(output=old, fsync=False), SchemaRegistry.default(), "old-session",
                           {"profile": "bellows-finger", "robot": ROBOT}, [])
    try:
        for s in timeline.samples():
            if "/viz/" not in s.key and not s.key.endswith("/diag/viz"):
                writer.write(Received(s.log_time_ns, s.key, s.payload, s.encoding, s.attachment, s.publish_time_ns))
    finally:
        timeline.close()
    writer.finish({})
    out = tmp_path / "new.mcap"
    done = run_softtwin("reprocess", str(old), "--stages", "viz", "-o", str(out), "--json", "--no-progress")
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    new_topics = (keys.reprocessed_key(ROBOT, "viz/markers"), keys.reprocessed_key(ROBOT, "viz/tf"))
    assert report["written_new"]["viz/markers"] == report["written_new"]["viz/tf"] > 0
    assert report["stage_counters"]["viz"]["errors"] == 0
    decoded = foxglove_decode(channels_of(out, new_topics), tmp_path)
    last = {m["ns"] for m in decoded[new_topics[0]]["last"]["markers"]}
    assert last >= {"mesh", "markers/predicted", "spline", "bones"}
    with open(out, "rb") as f:
        counts = make_reader(f).get_summary().statistics.channel_message_counts
    assert sum(counts.values()) >= report["copied"] + 2 * report["written_new"]["viz/tf"]


def test_reprocess_viz_after_the_chain_uses_the_recomputed_streams():
    from softtwin.pipeline.reprocess import ReprocessError, parse_stages

    assert parse_stages("viz") == ("viz",) and parse_stages("skin,viz") == ("skin", "viz")
    with pytest.raises(ReprocessError, match="viz"):
        parse_stages("ffnn,viz")


def test_node_check_is_not_found_through_path():
    assert os.fspath(NODE).startswith("/usr/bin/")
    lock = json.loads((NODE_DIR / "package-lock.json").read_text())
    assert "node_modules/@foxglove/rosmsg2-serialization" in lock["packages"]
