"""The real-robot loop on the virtual rig, command by command, with the bad inputs each refuses.

As a lab runs it, each bad input refused in one clear line: `softtwin session --profile
bellows-finger` -> `softtwin dataset --from` -> `softtwin calibrate` -> `softtwin reprocess` ->
`softtwin compare --truth footage`, over real Zenoh, real MCAP files and real ONNX models.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from softtwin.model.dataset import load_dataset
from st_helpers import bus_flags, run_softtwin

pytestmark = pytest.mark.e2e


def rewrite(src: Path, dst: Path, drop: tuple[str, ...] = (), session_meta: dict | None = None,
            empty: tuple[str, ...] = ()) -> Path:
    """A copy of a recording without the channels whose topic ends with one of `drop`, without the
    messages of those ending with one of `empty`, and with `session_meta` merged into its
    softtwin.session metadata."""
    with open(src, "rb") as f, open(dst, "wb") as g:
        reader = make_reader(f)
        summary = reader.get_summary()
        w = Writer(g)
        w.start()
        schema_ids, channel_ids = {}, {}
        for cid, ch in summary.channels.items():
            if ch.topic.endswith(drop) and drop:
                continue
            sc = summary.schemas.get(ch.schema_id)
            if sc is not None and sc.id not in schema_ids:
                schema_ids[sc.id] = w.register_schema(sc.name, sc.encoding, sc.data)
            channel_ids[cid] = w.register_channel(ch.topic, ch.message_encoding, schema_ids.get(ch.schema_id, 0),
                                                  dict(ch.metadata))
        for md in reader.iter_metadata():
            meta = dict(md.metadata)
            if md.name == "softtwin.session":
                meta.update(session_meta or {})
            w.add_metadata(md.name, meta)
        for a in reader.iter_attachments():
            w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        for _s, ch, m in reader.iter_messages(log_time_order=False):
            if ch.id in channel_ids and not (empty and ch.topic.endswith(empty)):
                w.add_message(channel_ids[ch.id], m.log_time, m.data, m.publish_time, m.sequence)
        w.finish()
    return dst


@pytest.fixture(scope="module")
def chain(tmp_path_factory):
    """A 6-configuration calibration session, its dataset and a small model."""
    folder = tmp_path_factory.mktemp("loop")
    cal = folder / "cal.mcap"
    r = run_softtwin("session", "--profile", "bellows-finger", "--configurations", "6", "--settle-max", "1.5",
                     "-o", str(cal), "--json", *bus_flags(), cwd=folder, timeout=120)
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    ds_path = folder / "cal.npz"
    d = run_softtwin("dataset", "--from", str(cal), "-o", str(ds_path), cwd=folder)
    assert d.returncode == 0, d.stderr
    model = folder / "m.onnx"
    c = run_softtwin("calibrate", str(ds_path), "-o", str(model), "--epochs", "30", "--restarts", "1", "--quiet",
                     cwd=folder, timeout=300)
    assert c.returncode == 0, c.stderr
    return {"folder": folder, "cal": cal, "summary": summary, "dataset": ds_path, "dataset_out": d.stdout,
            "model": model, "calibrate_out": c.stdout}


def channels(path: Path) -> dict[str, int]:
    with open(path, "rb") as f:
        s = make_reader(f).get_summary()
    return {s.channels[cid].topic: n for cid, n in s.statistics.channel_message_counts.items()}


def test_session_records_sensors_set_points_frames_and_footage_in_mm(chain):
    s = chain["summary"]
    assert s["ended"] == "all configurations done" and s["configurations"]["done"] == 6
    assert s["actuator_board"]["acknowledged"] == 12 and s["recording"]["error"] is None
    got = channels(chain["cal"])
    for stream in ("sensors/raw", "actuator/setpoint", "camera/image", "footage/markers", "footage/markers_mm",
                   "truth/markers", "truth/armature"):
        assert got.get(f"softtwin/f1/{stream}", 0) > 0, (stream, got)
    assert got["softtwin/f1/actuator/setpoint"] == 6 + s["configurations"]["settled"]
    assert got["softtwin/f1/sensors/raw"] == s["samples"]
    assert not Path(f"{chain['cal']}.active").exists()
    with open(chain["cal"], "rb") as f:
        reader = make_reader(f)
        names = [a.name for a in reader.iter_attachments()]
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}["softtwin.session"]
    assert "camera_model.json" in names and meta["profile"] == "bellows-finger"
    assert json.loads(meta["calibration"])["plan"]["count"] == 6


def test_dataset_from_footage_has_provenance_and_counts_per_reason(chain):
    ds = load_dataset(chain["dataset"])
    out = chain["dataset_out"]
    assert "dropped" in out and "too fast" in out and "occluded" in out and "mis ordered" in out
    assert ds.meta["labels"] == "footage" and ds.meta["label_stream"] == "footage/markers_mm"
    src = ds.meta["sources"][0]
    assert src["path"] == str(chain["cal"].resolve()) and len(src["sha256"]) == 64 and src["session_id"]
    assert ds.meta["camera_model_sha256"] == [src["camera_model_sha256"]] and src["camera_model_sha256"]
    counts = ds.meta["pairing"]["counts"]
    dropped = sum(counts[k] for k in ("missing", "occluded", "mis_ordered", "too_fast", "sensor_outlier"))
    assert counts["kept"] == len(ds) and counts["kept"] + dropped == counts["sensor_frames"]
    assert ds.configuration is not None and set(ds.configuration.tolist()) <= set(range(6))
    assert ds.input_names[0] == "s0.r" and ds.target_names[:2] == ("m0.x", "m0.y")
    # the fixed base marker: one target for the session, its rest position as this unit's footage measures it
    np.testing.assert_allclose(ds.targets[:, :2], np.tile(ds.targets[0, :2], (len(ds), 1)))
    np.testing.assert_allclose(ds.targets[0, :2], [15.0, 0.0], atol=0.5)


def test_model_card_says_footage_labels_and_the_block_split(chain):
    card = json.loads(chain["model"].with_name("m.card.json").read_text())
    assert card["labels"] == "footage" and card["split"]["method"] == "blocks"
    assert card["provenance"]["sources"][0]["session_id"]
    parts = card["split"]["groups"]["parts"]
    assert sum(p["configurations"] for p in parts.values()) == len(set(load_dataset(chain["dataset"]).configuration))
    assert "split: blocks" in chain["calibrate_out"]


def test_reprocess_and_compare_against_footage(chain, tmp_path):
    out = tmp_path / "out.mcap"
    r = run_softtwin("reprocess", str(chain["cal"]), "--model", str(chain["model"]), "--stages", "ffnn,shape",
                     "-o", str(out), "--no-progress")
    assert r.returncode == 0, r.stderr
    c = run_softtwin("compare", str(out), "--truth", "footage", "-o", str(tmp_path / "rep"), "--json",
                     "--no-progress")
    assert c.returncode == 0, c.stderr
    s = json.loads(c.stdout)
    main = s["comparisons"][0]
    assert s["truth"] == "footage/markers_mm" and main["pairs"] > 10 and np.isfinite(main["markers"]["rmse"])


# --- bad input: one clear line, no traceback ----------------------------------------------------------
def refused(r, *needles: str, code: int = 2) -> None:
    assert r.returncode == code, (r.returncode, r.stdout, r.stderr)
    assert "Traceback" not in r.stderr, r.stderr
    for n in needles:
        assert n in r.stderr, r.stderr


def test_session_refuses_a_real_camera_without_a_camera_model(tmp_path):
    r = run_softtwin("session", "--profile", "bellows-finger", "--port", str(tmp_path / "s"), "--actuator-port",
                     str(tmp_path / "a"), "--camera", "device:0", "-o", str(tmp_path / "x.mcap"), *bus_flags())
    refused(r, "--camera-model", "softtwin camera model")
    bad = tmp_path / "cam.json"
    bad.write_text("{}")
    r = run_softtwin("session", "--profile", "bellows-finger", "--camera-model", str(bad), "-o",
                     str(tmp_path / "x.mcap"), *bus_flags())
    refused(r, "cannot read the camera model")
    r = run_softtwin("session", "--profile", "bellows-finger", "--port", str(tmp_path / "s"), "-o",
                     str(tmp_path / "x.mcap"), *bus_flags())
    refused(r, "--actuator-port")
    assert not (tmp_path / "x.mcap").exists()


def test_session_refuses_an_existing_output(chain):
    r = run_softtwin("session", "--profile", "bellows-finger", "-o", str(chain["cal"]), *bus_flags())
    refused(r, "already exists")


def test_dataset_refuses_a_recording_without_footage(chain, tmp_path):
    bare = rewrite(chain["cal"], tmp_path / "bare.mcap", drop=("footage/markers_mm",))
    refused(run_softtwin("dataset", "--from", str(bare), "-o", str(tmp_path / "d.npz")),
            "no footage/markers_mm", "pixels only")
    none = rewrite(chain["cal"], tmp_path / "none.mcap", drop=("footage/markers_mm", "footage/markers"))
    refused(run_softtwin("dataset", "--from", str(none), "-o", str(tmp_path / "d.npz")), "no footage channel")
    assert not (tmp_path / "d.npz").exists()


def test_dataset_refuses_a_file_from_another_profile(chain, tmp_path):
    other = rewrite(chain["cal"], tmp_path / "other.mcap", session_meta={"profile": "flex-finger"})
    refused(run_softtwin("dataset", "--from", str(other), "-o", str(tmp_path / "d.npz")),
            "recorded with profile flex-finger, not bellows-finger")


def test_dataset_refuses_a_truncated_file(chain, tmp_path):
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(chain["cal"].read_bytes()[: chain["cal"].stat().st_size // 2])
    refused(run_softtwin("dataset", "--from", str(cut), "-o", str(tmp_path / "d.npz")), "softtwin recover")


def test_dataset_says_when_no_frame_is_kept(chain, tmp_path):
    silent = rewrite(chain["cal"], tmp_path / "silent.mcap", empty=("footage/markers_mm",))
    refused(run_softtwin("dataset", "--from", str(silent), "-o", str(tmp_path / "d.npz")),
            "no frame kept", "missing")
    refused(run_softtwin("dataset", "--from", str(chain["cal"]), "-o", str(tmp_path / "d.npz"), "--labels", "footage",
                         "--robot", "nobody"), "no softtwin/nobody/sensors/raw")


def test_calibrate_refuses_a_random_split_of_recorded_frames(chain, tmp_path):
    refused(run_softtwin("calibrate", str(chain["dataset"]), "-o", str(tmp_path / "m.onnx"), "--split", "random",
                         "--quiet"), "leaks")
    broken = tmp_path / "cut.npz"
    broken.write_bytes(chain["dataset"].read_bytes()[:100])
    refused(run_softtwin("calibrate", str(broken), "-o", str(tmp_path / "m.onnx"), "--quiet"), "not a readable dataset")


def test_reprocess_and_compare_refuse_a_truncated_file(chain, tmp_path):
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(chain["cal"].read_bytes()[: chain["cal"].stat().st_size // 2])
    refused(run_softtwin("reprocess", str(cut), "--model", str(chain["model"]), "-o", str(tmp_path / "o.mcap")),
            "softtwin recover")
    refused(run_softtwin("compare", str(cut), "--truth", "footage", "-o", str(tmp_path / "rep")), "softtwin recover")


def test_compare_says_when_there_is_no_footage_channel(chain, tmp_path):
    bare = rewrite(chain["cal"], tmp_path / "bare.mcap", drop=("footage/markers_mm",))
    out = tmp_path / "out.mcap"
    assert run_softtwin("reprocess", str(bare), "--model", str(chain["model"]), "--stages", "ffnn,shape", "-o",
                        str(out), "--no-progress").returncode == 0
    c = run_softtwin("compare", str(out), "--truth", "footage", "-o", str(tmp_path / "rep"), "--no-progress")
    assert c.returncode == 1 and "Traceback" not in c.stderr
    assert "no footage/markers_mm" in c.stdout + c.stderr


def test_calibrate_ridge_baseline_runs_in_the_ffnn_stage(chain, tmp_path):
    ridge = tmp_path / "ridge.onnx"
    r = run_softtwin("calibrate", str(chain["dataset"]), "--ridge", "-o", str(ridge))
    assert r.returncode == 0, r.stderr
    card = json.loads(ridge.with_name("ridge.card.json").read_text())
    assert card["network"]["architecture"] == "ridge" and card["split"]["method"] == "blocks"
    from softtwin.model.ffnn_stage import FfnnCore
    from softtwin.profiles import load_profile

    core = FfnnCore(load_profile("bellows-finger"), model_path=ridge)
    ds = load_dataset(chain["dataset"])
    out = core.step({"header": {"stamp": {"sec": 1, "nanosec": 0}}, "values": ds.inputs[0],
                     "channel_names": list(ds.input_names)})
    assert out is not None and np.all(np.isfinite(out["positions"])) and len(out["positions"]) == 12
