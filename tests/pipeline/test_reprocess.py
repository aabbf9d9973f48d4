"""`softtwin reprocess`: the stage cores rerun over a recording, no Zenoh.

The recording is built in-process with SessionWriter from virtual-actuator samples, as the live
source and a live ffnn stage would publish them (sensor frames, ground truth, live markers), plus
a channel with a foreign attachment and one with an unknown encoding, so every layout case of
the writer is carried through.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from softtwin import keys
from softtwin.bus.attachment import seq_attachment
from softtwin.cli.main import main
from softtwin.msgs import ARMATURE_POSE, MARKER_SET, MESH_TOPOLOGY, MESH_VERTICES, SENSOR_FRAME, SPLINE, stamp_to_ns
from softtwin.pipeline.model_setup import ensure_model
from softtwin.pipeline.reprocess import ReprocessError, parse_stages, reprocess
from softtwin.profiles import load_profile
from softtwin.record import layout
from softtwin.record.writer import Received, SessionWriter, WriterConfig
from softtwin.replay.timeline import Timeline
from softtwin.sources.live import sensor_frame, truth_messages

ROBOT = "f1"
T0 = 1_760_000_000_000_000_000
FRAMES = 400
MESH_VERTICES_TEST = 1000
SHARED_DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data"


@pytest.fixture(scope="module")
def profile():
    return load_profile("bellows-finger")


@pytest.fixture(scope="module")
def registry():
    from softtwin.msgs import SchemaRegistry
    return SchemaRegistry.default()


@pytest.fixture(scope="module")
def model(profile, tmp_path_factory):
    path, _card = ensure_model(profile, tmp_path_factory.mktemp("model") / "good.onnx", n=300, seed=0,
                               say=lambda _m: None)
    return path


def build_recording(path, profile, registry, model=None, frames=FRAMES, robots=(ROBOT,), seed=3,
                    split_size=None):
    """A recording like `softtwin demo` writes (sensors, truth, optional live markers), in sensor time."""
    from softtwin.model.ffnn_stage import FfnnCore
    from softtwin.sim.actuator import VirtualActuator

    writer = SessionWriter(WriterConfig(output=path, chunk_size_bytes=16 * 1024, split_size_bytes=split_size,
                                        fsync=False),
                           registry, "source-session", {"profile": profile.name, "robot": robots[0],
                                                        "pipeline": json.dumps({"mesh_vertices": MESH_VERTICES_TEST})},
                           [("live-model.onnx", "application/onnx", b"not really a model")])
    live = FfnnCore(profile, model_path=model) if model is not None else None
    enc = {t: registry.zenoh_encoding(t) for t in (SENSOR_FRAME, MARKER_SET, ARMATURE_POSE)}
    truth = {r: {} for r in robots}
    outliers = {r: set() for r in robots}
    seqs = {}

    def put(t_log, key, type_name, msg, t_pub, attachment="seq"):
        if attachment == "seq":
            attachment = seq_attachment(seqs.setdefault(key, 0))
            seqs[key] += 1
        writer.write(Received(t_log, key, registry.encode(type_name, msg), enc[type_name], attachment, t_pub))
        if split_size and writer.due_split():
            writer.split({"received_total": "0"})

    actuators = {r: VirtualActuator(profile, seed=seed + k) for k, r in enumerate(robots)}
    for i in range(frames):
        for k, robot in enumerate(robots):
            t = T0 + i * 10_000_000 + k * 1_000_000
            sample = actuators[robot].step_auto(0.01, t_ns=t)
            frame = sensor_frame(profile, t, i, sample.counts, "sim")
            put(t + 40_000, keys.data_key(robot, "sensors/raw"), SENSOR_FRAME, frame, t + 1_000)
            for name, msg in truth_messages(profile, sample).items():
                put(t + 60_000, keys.data_key(robot, name), keys.stream(name).type_name, msg, t + 2_000)
            truth[robot][t] = np.asarray(sample.markers_mm, dtype=np.float64).ravel()
            if sample.outlier:
                outliers[robot].add(t)
            if live is not None:
                out = live.step(registry.decode(SENSOR_FRAME, registry.encode(SENSOR_FRAME, frame)))
                if out is not None:
                    put(t + 150_000, keys.data_key(robot, "markers"), MARKER_SET, out, t + 120_000)
        if i % 50 == 0:  # a foreign attachment (companion record) and an unknown encoding
            t = T0 + i * 10_000_000
            writer.write(Received(t + 5, keys.custom_data_key(robots[0], "notes"), json.dumps({"i": i}).encode(),
                                  "application/json", b"foreign-attachment", t))
            writer.write(Received(t + 7, keys.custom_data_key(robots[0], "blob"), bytes([i % 256]) * 7,
                                  "zenoh/bytes", None, t))
    files = writer.finish({"received_total": "0", "dropped_total": "0"})
    return files, truth, outliers


@pytest.fixture(scope="module")
def recording(profile, registry, model, tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "live.mcap"
    files, truth, outliers = build_recording(path, profile, registry, model=model)
    assert files == [path]
    return path, truth[ROBOT], outliers[ROBOT]


@pytest.fixture(scope="module")
def good(recording, model, tmp_path_factory):
    out = tmp_path_factory.mktemp("out") / "re.mcap"
    report = reprocess([recording[0]], model, out, profile="bellows-finger", robot=None,
                       stages="ffnn,shape,skin", progress=False, metadata={"command": "test"})
    return out, report


def raw_messages(path):
    """Every record of a file as (topic, log_time, publish_time, sequence, data), per topic, plus channels."""
    per_topic, channels = {}, {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        for cid, ch in summary.channels.items():
            schema = summary.schemas.get(ch.schema_id)
            channels[ch.topic] = (ch.message_encoding, dict(ch.metadata),
                                  None if schema is None else (schema.name, schema.encoding, bytes(schema.data)))
        for _s, ch, m in reader.iter_messages(log_time_order=False):
            per_topic.setdefault(ch.topic, []).append((m.log_time, m.publish_time, m.sequence, bytes(m.data)))
    return {t: sorted(v) for t, v in per_topic.items()}, channels


def decoded(path, registry, topic, type_name):
    with open(path, "rb") as f:
        return [(m.log_time, m.publish_time, registry.decode(type_name, m.data))
                for _s, _c, m in make_reader(f).iter_messages(topics=[topic])]


def metadata_of(path):
    with open(path, "rb") as f:
        return {r.name: dict(r.metadata) for r in make_reader(f).iter_metadata()}


def by_stamp(rows):
    return {stamp_to_ns(msg["header"]["stamp"]): (lt, pt, msg) for lt, pt, msg in rows}


# ---------------------------------------------------------------------------------------------
def test_every_frame_gives_markers_spline_armature_with_source_times(good, recording, registry):
    out, report = good
    src, truth, outliers = recording
    assert report.input_frames == FRAMES and report.decode_errors == 0
    ffnn = report.tallies["ffnn"]
    assert ffnn.details["out_of_range"] == len(outliers)  # the simulator's spikes, and only those, are refused
    sensors = by_stamp(decoded(src, registry, keys.data_key(ROBOT, "sensors/raw"), SENSOR_FRAME))
    expected = set(sensors) - outliers
    assert len(expected) >= FRAMES - 5
    for stream, type_name in (("markers", MARKER_SET), ("spline", SPLINE), ("armature", ARMATURE_POSE)):
        rows = decoded(out, registry, keys.reprocessed_key(ROBOT, stream), type_name)
        got = by_stamp(rows)
        assert len(rows) == len(got) == len(expected), stream
        assert set(got) == expected, stream
        for t, (lt, pt, _msg) in got.items():
            assert (lt, pt) == sensors[t][:2], stream  # log and publish time of the source frame
    assert report.written_new["markers"] == len(expected)


def test_reprocessed_markers_match_truth_and_the_live_stage(good, recording, registry):
    out, _ = good
    _src, truth, _ = recording
    rep = by_stamp(decoded(out, registry, keys.reprocessed_key(ROBOT, "markers"), MARKER_SET))
    live = by_stamp(decoded(out, registry, keys.data_key(ROBOT, "markers"), MARKER_SET))
    assert set(rep) == set(live)
    for t in rep:  # the same model on the same frames: bit-identical to the live stage
        np.testing.assert_array_equal(rep[t][2]["positions"], live[t][2]["positions"])
    err = np.array([np.linalg.norm((rep[t][2]["positions"] - truth[t]).reshape(-1, 2), axis=1) for t in rep])
    assert np.sqrt(np.mean(err ** 2)) < 1.0


def test_mesh_is_rate_limited_in_sensor_time_with_topology(good, registry):
    out, report = good
    meshes = decoded(out, registry, keys.reprocessed_key(ROBOT, "mesh"), MESH_VERTICES)
    topo = decoded(out, registry, keys.reprocessed_key(ROBOT, "mesh/topology"), MESH_TOPOLOGY)
    duration_s = FRAMES * 0.01
    assert abs(len(meshes) - duration_s * 30) <= duration_s * 30 * 0.35  # 30 Hz in sensor time (100 Hz frames)
    assert len(topo) == 1 and topo[0][0] == meshes[0][0]
    n = topo[0][2]["vertex_count"]
    assert n == report.tallies["skin"].details["vertices"] and meshes[0][2]["positions_mm"].size == 3 * n
    stamps = [stamp_to_ns(m["header"]["stamp"]) for _, _, m in meshes]
    assert min(np.diff(stamps)) >= 1e9 / 30


def test_original_streams_are_byte_identical(good, recording):
    out, _ = good
    src, _, _ = recording
    before, ch_before = raw_messages(src)
    after, ch_after = raw_messages(out)
    assert any(t.startswith(layout.COMPANION_PREFIX) for t in before)  # the foreign attachment case is covered
    for topic, rows in before.items():
        assert after[topic] == rows, topic
        assert ch_after[topic] == ch_before[topic], topic
    new = set(after) - set(before)
    assert new and all(keys.parse_data_key(t)[1].startswith("reprocessed/") for t in new)
    # and read back as samples (attachments rebuilt), the originals are the same samples
    tl_in, tl_out = Timeline([src]), Timeline([out])
    try:
        a = [s for s in tl_in.samples()]
        b = [s for s in tl_out.samples() if s.key in before]
        assert a == b
    finally:
        tl_in.close()
        tl_out.close()


def test_metadata_names_model_sources_and_versions(good, recording, model):
    out, report = good
    src = recording[0]
    meta = metadata_of(out)[layout.SESSION_METADATA]
    assert meta["reprocess.model_sha256"] == hashlib.sha256(model.read_bytes()).hexdigest() == report.model_sha256
    assert meta["reprocess.model"] == str(model.resolve())
    sources = json.loads(meta["reprocess.sources"])
    assert sources[0]["path"] == str(src.resolve())
    assert sources[0]["sha256"] == hashlib.sha256(src.read_bytes()).hexdigest()
    assert sources[0]["session_id"] == "source-session"
    assert meta["reprocess.stages"] == "ffnn,shape,skin" and meta["robot"] == ROBOT
    for dist in ("softtwin", "onnxruntime", "mcap", "numpy"):
        assert meta[dist]
    assert json.loads(meta["source.session"])["profile"] == "bellows-finger"
    assert meta["command"] == "test"
    with open(out, "rb") as f:
        names = [a.name for a in make_reader(f).iter_attachments()]
    assert "live-model.onnx" in names and f"reprocessed/{model.name}" in names
    assert any(n.startswith("reprocessed/") and n.endswith(".glb") for n in names)


def _markers(path, registry):
    return by_stamp(decoded(path, registry, keys.reprocessed_key(ROBOT, "markers"), MARKER_SET))


def _rms_difference(a, b):
    common = sorted(set(a) & set(b))
    assert len(common) > FRAMES // 2
    d = np.array([np.linalg.norm((a[t][2]["positions"] - b[t][2]["positions"]).reshape(-1, 2), axis=1)
                  for t in common])
    return float(np.sqrt(np.mean(d ** 2)))


def test_a_network_trained_on_shuffled_inputs_gives_clearly_different_markers(good, recording, model, registry,
                                                                              tmp_path):
    from softtwin.model.calibrate import CalibrationConfig, calibrate, write_model
    from softtwin.model.dataset import load_dataset

    ds = load_dataset(model.with_suffix(".dataset.npz"))
    perm = np.random.default_rng(7).permutation(len(ds))
    shuffled = dataclasses.replace(ds, inputs=ds.inputs[perm])  # inputs no longer belong to their targets
    result = calibrate(shuffled, CalibrationConfig(restarts=1, epochs=60, seed=1))
    wrong, _ = write_model(result, tmp_path / "shuffled.onnx")
    out = tmp_path / "wrong.mcap"
    reprocess([recording[0]], wrong, out, stages="ffnn,shape")
    diff = _rms_difference(_markers(out, registry), _markers(good[0], registry))
    _, truth, _ = recording
    wrong_markers = _markers(out, registry)
    err = np.sqrt(np.mean([np.sum((m[2]["positions"] - truth[t]) ** 2) / 6 for t, m in wrong_markers.items()]))
    print(f"shuffled-input network: {diff:.1f} mm from the good one, {err:.1f} mm from truth")
    assert diff > 3.0 and err > 3.0, (diff, err)  # mm; the good model is well under 1 mm


def test_the_2018_network_in_pixels_gives_clearly_different_markers(good, recording, registry, tmp_path):
    src = SHARED_DATA / "softgripper-2018" / "ffnn-16-10-12.json"
    if not src.is_file():
        pytest.skip("the 2018 network is not in ../shared/data")
    from softtwin.camera.model import CameraModel

    ref = tmp_path / "ref.onnx"
    assert main(["import-matlab", str(src), "-o", str(ref)]) == 0
    out = tmp_path / "ref.mcap"
    with pytest.raises(ReprocessError, match="pixels .*--camera-model"):
        reprocess([recording[0]], ref, out, stages=("ffnn",))        # pixels are never published as mm
    assert not out.exists()
    report = reprocess([recording[0]], ref, out, stages=("ffnn",), camera_model=CameraModel.for_sim())
    assert set(report.written_new) == {"markers"}
    assert "image pixels" in metadata_of(out)[layout.SESSION_METADATA]["reprocess.model_outputs"]
    with open(out, "rb") as f:
        names = {a.name for a in make_reader(f).iter_attachments()}
    assert "reprocessed/ffnn_camera_model.json" in names
    assert _rms_difference(_markers(out, registry), _markers(good[0], registry)) > 10.0


def test_shape_skin_from_recorded_markers(recording, tmp_path, registry):
    out = tmp_path / "shape.mcap"
    report = reprocess(recording[0], None, out, stages="shape,skin", mesh_vertices=500)
    live = decoded(out, registry, keys.data_key(ROBOT, "markers"), MARKER_SET)
    arm = by_stamp(decoded(out, registry, keys.reprocessed_key(ROBOT, "armature"), ARMATURE_POSE))
    assert report.input_frames == len(live) == len(arm)
    assert abs(report.tallies["skin"].details["vertices"] - 500) < 100  # the procedural mesh rounds
    assert keys.reprocessed_key(ROBOT, "markers") not in raw_messages(out)[0]


def test_split_session_manifest_and_robot_choice(profile, registry, model, tmp_path):
    files, _truth, outliers = build_recording(tmp_path / "multi.mcap", profile, registry, frames=120,
                                              robots=("f1", "f2"), split_size=64 * 1024)
    assert len(files) >= 2
    manifest = tmp_path / "multi.session.json"
    with pytest.raises(ReprocessError, match="several robots"):
        reprocess([manifest], model, tmp_path / "x.mcap")
    assert not (tmp_path / "x.mcap").exists()
    report = reprocess([manifest], model, tmp_path / "f2.mcap", robot="f2", stages="ffnn,shape")
    assert report.input_frames == 120
    assert report.written_new["armature"] == 120 - len(outliers["f2"])
    before = {}
    for f in files:
        for topic, rows in raw_messages(f)[0].items():
            before.setdefault(topic, []).extend(rows)
    after = raw_messages(tmp_path / "f2.mcap")[0]
    for topic, rows in before.items():
        assert after[topic] == sorted(rows), topic


def test_parse_stages():
    assert parse_stages("ffnn,shape,skin") == ("ffnn", "shape", "skin")
    assert parse_stages(" shape , skin ") == ("shape", "skin")
    for bad in ("ffnn,skin", "skin,shape", "", "ffnn,nope"):
        with pytest.raises(ReprocessError):
            parse_stages(bad)


def test_reprocessed_key_validates():
    assert keys.reprocessed_key("f1", "mesh/topology") == "softtwin/f1/reprocessed/mesh/topology"
    for robot, stream in (("F1", "markers"), ("f1", "nope"), ("f1", "diag/ffnn"), ("a*", "markers")):
        with pytest.raises(ValueError):
            keys.reprocessed_key(robot, stream)


# ---------------------------------------------------------------------------------------------
def _cli(capsys, *args):
    code = main(["reprocess", *map(str, args)])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_cli_runs_and_prints_a_report(recording, model, tmp_path, capsys):
    out = tmp_path / "cli.mcap"
    code, stdout, err = _cli(capsys, recording[0], "--model", model, "-o", out, "--stages", "ffnn,shape", "--json")
    assert code == 0, err
    body = json.loads(stdout)
    assert body["input_frames"] == FRAMES and body["files"] == [str(out)]


@pytest.mark.parametrize("case", ["missing model", "garbage model", "garbage file", "missing file", "output exists",
                                  "no model", "wrong robot", "garbage camera model"])
def test_cli_errors_are_one_line_and_exit_2(case, recording, model, tmp_path, capsys):
    src, out = recording[0], tmp_path / "o.mcap"
    args = [src, "--model", model, "-o", out]
    if case == "missing model":
        args[2] = tmp_path / "absent.onnx"
    elif case == "garbage model":
        args[2] = tmp_path / "garbage.onnx"
        args[2].write_bytes(b"\x00garbage" * 100)
    elif case == "garbage file":
        args[0] = tmp_path / "garbage.mcap"
        args[0].write_bytes(np.random.default_rng(0).bytes(4000))
    elif case == "missing file":
        args[0] = tmp_path / "absent.mcap"
    elif case == "output exists":
        out.write_bytes(b"keep me")
    elif case == "no model":
        args = [src, "-o", out]
    elif case == "wrong robot":
        args += ["--robot", "nobody"]
    elif case == "garbage camera model":
        (tmp_path / "cam.json").write_bytes(b"\x00\x01 not json")
        args += ["--camera-model", tmp_path / "cam.json"]
    code, stdout, err = _cli(capsys, *args)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("softtwin: error: "), err
    if case == "output exists":
        assert out.read_bytes() == b"keep me"
    else:
        assert not out.exists() and not (tmp_path / "o.mcap.active").exists()


@pytest.fixture(scope="module")
def e2e_model(profile, tmp_path_factory):
    """A small end-to-end model (sensors -> bellow bends), trained on the virtual actuator."""
    from softtwin.model.calibrate import CalibrationConfig, calibrate, write_model
    from softtwin.sim.dataset import make_calibration_dataset

    result = calibrate(make_calibration_dataset(profile, n=300, seed=0),
                       CalibrationConfig(end_to_end=True, restarts=1, epochs=200))
    return write_model(result, tmp_path_factory.mktemp("e2e") / "e2e.onnx")[0]


def test_an_end_to_end_model_runs_offline_as_pose_skin(recording, e2e_model, registry, tmp_path):
    out = tmp_path / "e2e.mcap"
    report = reprocess([recording[0]], e2e_model, out, mesh_vertices=500)
    assert report.stages == ("pose", "skin")
    assert set(report.written_new) == {"armature", "mesh", "mesh/topology"}
    arm = by_stamp(decoded(out, registry, keys.reprocessed_key(ROBOT, "armature"), ARMATURE_POSE))
    truth = by_stamp(decoded(out, registry, keys.data_key(ROBOT, "truth/armature"), ARMATURE_POSE))
    assert len(arm) == report.tallies["pose"].output > 0.9 * FRAMES
    err = [np.linalg.norm(np.reshape(m[2]["positions_mm"], (-1, 3)) - np.reshape(truth[t][2]["positions_mm"], (-1, 3)),
                          axis=1) for t, m in arm.items()]
    assert float(np.sqrt(np.mean(np.square(err)))) < 3.0
    assert metadata_of(out)[layout.SESSION_METADATA]["reprocess.stages"] == "pose,skin"
    assert parse_stages("pose,skin") == ("pose", "skin")
    with pytest.raises(ReprocessError, match="not a run"):
        parse_stages("pose,shape")
