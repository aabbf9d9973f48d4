"""The file conversion (`softtwin.view.fileconv`: chunks, batches, columns) against the per-message `Converter`,
and its parts: the batch CDR decoder, the vectorised bone chain, the numpy camera projection, the stretched
recordings of the memory benchmark."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from softtwin.msgs import SchemaRegistry, header


def _rows_by_entity(path: Path) -> dict:
    """Entity -> component -> sorted [((log, index, publish), value)], and the last static value of each."""
    import pyarrow as pa
    from rerun.chunk import RrdReader

    out: dict = defaultdict(lambda: defaultdict(list))
    for ch in RrdReader(path).stream():
        rb = ch.to_record_batch()
        names = rb.schema.names
        comps = [n for n in names if ":" in n and not n.startswith("rerun.")]
        if "message_log_time" not in names:
            for n in comps:
                out[ch.entity_path]["static " + n] = [rb.column(n).to_pylist()[-1]]
            continue
        keys = list(zip(rb.column("message_log_time").cast(pa.int64()).to_pylist(),
                        rb.column("message").to_pylist(),
                        rb.column("message_publish_time").cast(pa.int64()).to_pylist()))
        for n in comps:
            out[ch.entity_path][n].extend(zip(keys, rb.column(n).to_pylist()))
    return {e: {c: sorted(v, key=lambda r: r[0]) if not c.startswith("static") else v for c, v in cs.items()}
            for e, cs in out.items() if e != "/__properties"}


def _close(a, b) -> bool:
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_close(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and isinstance(b, float):
        return abs(a - b) <= 1e-6 * max(1.0, abs(a))
    return a == b


def test_file_conversion_equals_the_per_message_converter(demo_recording, tmp_path):
    """Every entity, row, timeline value and component value of `convert` (chunked, batched) is what the
    per-message `Converter` (the live path) logs for the same recording."""
    import rerun as rr

    from softtwin.replay.timeline import Timeline
    from softtwin.view.convert import Converter, camera_projector, convert
    from softtwin.view.mcapscan import chunked

    def sink(name):
        rec = rr.RecordingStream("softtwin-test", recording_id=name)
        rec.save(str(tmp_path / f"{name}.rrd"))
        return rec

    tl = Timeline([demo_recording])
    try:
        assert chunked(tl)
        project = camera_projector(tl)
        rec = sink("batched")
        stats = convert(tl, rec, progress=False, project=project)
        rec.flush()
        rec = sink("per-message")
        conv = Converter(rec, project=project)
        for i, sample in enumerate(tl.samples(file_order=True)):
            conv.add(i, sample)
        conv.flush()
        rec.flush()
    finally:
        tl.close()
    assert stats.messages == conv.stats.messages and stats.logged == conv.stats.logged
    assert stats.skipped == conv.stats.skipped
    a, b = _rows_by_entity(tmp_path / "batched.rrd"), _rows_by_entity(tmp_path / "per-message.rrd")
    assert set(a) == set(b)
    for entity in a:
        assert set(a[entity]) == set(b[entity]), entity
        for comp, rows in a[entity].items():
            other = b[entity][comp]
            if comp.startswith("static"):
                assert _close(rows, other), (entity, comp)
                continue
            assert len(rows) == len(other), (entity, comp)
            assert [r[0] for r in rows] == [r[0] for r in other], (entity, comp)
            assert all(_close(x[1], y[1]) for x, y in zip(rows, other)), (entity, comp)


def _messages(reg):
    """(type, message) pairs: the same layout repeated, then sizes and strings that change."""
    ms = "softtwin_msgs/msg/MarkerSet"
    out = []
    for i in range(6):
        out.append((ms, dict(reg.defaults(ms), header=header(1000 + i, "base"), source="ffnn", units="mm", dims=3,
                             ids=np.arange(4, dtype=np.uint32), positions=np.arange(12.0) + i)))
    # same size, another frame id of the same length: a different layout of the same bytes count
    out.append((ms, dict(out[0][1], header=header(2000, "b4se"))))
    out.append((ms, dict(out[0][1], ids=np.arange(3, dtype=np.uint32), positions=np.arange(9.0))))
    ap = "softtwin_msgs/msg/ArmaturePose"
    for i in range(3):
        out.append((ap, dict(reg.defaults(ap), header=header(i, "base"), bone_names=["a", "bb", "ccc"],
                             parent_indices=np.array([-1, 0, 1], np.int32), relative_to_parent=True,
                             positions_mm=np.arange(9.0) * i, orientations_xyzw=np.tile([0.0, 0, 0, 1], 3))))
    return out


def test_batch_decoder_reads_what_the_registry_decodes():
    from softtwin.view.cdrbatch import BatchDecoder

    reg = SchemaRegistry.default()
    by_type: dict = defaultdict(list)
    for t, m in _messages(reg):
        by_type[t].append(reg.encode(t, m))
    for t, payloads in by_type.items():
        payloads = payloads + [payloads[0][:-3]]  # a truncated one at the end
        dec = BatchDecoder(reg.definition(t), reg.definition)
        bad: list = []
        runs = list(dec.runs(b"".join(payloads), np.array([len(p) for p in payloads]), bad.append))
        assert bad == [len(payloads) - 1]
        seen = []
        for run in runs:
            for j, i in enumerate(run.index.tolist()):
                seen.append(i)
                want = reg.decode(t, payloads[i])
                for name, (kind, _off, _n, _dt) in run.layout.spans.items():
                    v = want
                    for part in name.split("."):
                        v = v[part]
                    if kind == "s":
                        assert run.scalar(name)[j] == v, name
                    elif kind == "a":
                        assert np.array_equal(run.array(name)[j], np.asarray(v).astype(run.array(name).dtype)), name
                    elif kind == "str":
                        assert run.string(name) == v, name
                    else:
                        assert run.strings(name) == list(v), name
        assert seen == list(range(len(payloads) - 1))
    # the repeated layout is one run, the frame id that differs is not in it
    dec = BatchDecoder(reg.definition("softtwin_msgs/msg/MarkerSet"), reg.definition)
    ms = by_type["softtwin_msgs/msg/MarkerSet"][:7]
    runs = list(dec.runs(b"".join(ms), np.array([len(p) for p in ms]), lambda i: None))
    assert [r.n for r in runs] == [6, 1]


def test_vectorised_bone_chain_equals_the_per_pose_one():
    from softtwin.view.convert import _chain_to_base
    from softtwin.view.fileconv import chain_to_base

    rng = np.random.default_rng(3)
    n, nb = 5, 6
    parents = [-1, 0, 1, 1, 3, 4]
    pos = rng.normal(size=(n, nb, 3)) * 10
    q = rng.normal(size=(n, nb, 4))
    q /= np.linalg.norm(q, axis=2, keepdims=True)
    got = chain_to_base(pos, q, parents)
    for i in range(n):
        want = np.array(_chain_to_base(pos[i].tolist(), q[i].tolist(), parents))
        assert np.allclose(got[i], want, atol=1e-9)


@pytest.mark.parametrize("ncoef", [4, 5, 8])
def test_numpy_projection_equals_opencv(ncoef):
    import cv2

    from softtwin.camera.calibration import CameraCalibration
    from softtwin.camera.model import CameraModel
    from softtwin.view.convert import _numpy_projector

    rng = np.random.default_rng(ncoef)
    dist = rng.normal(size=ncoef) * np.array([0.1, 0.05, 0.001, 0.001, 0.01, 0.01, 0.005, 0.005])[:ncoef]
    cam = np.array([[700.0, 0.3, 320.0], [0.0, 710.0, 240.0], [0.0, 0.0, 1.0]])
    cal = CameraCalibration(camera_matrix=cam, dist_coeffs=dist, image_size=(640, 480), rms_px=0.0)
    model = CameraModel(cal, np.array([3.1, 0.05, -0.08]), np.array([-50.0, 30.0, 200.0]))
    project = _numpy_projector(model)
    assert project is not None
    pts = rng.normal(size=(500, 3)) * 30 + [0, 60, 0]
    want, _ = cv2.projectPoints(pts.reshape(-1, 1, 3), model.rvec, model.tvec_mm, cam, dist)
    assert np.allclose(project(pts), want.reshape(-1, 2), atol=1e-7)


def test_stretched_recording_converts_to_as_many_rows(demo_recording, tmp_path):
    """The memory benchmark's long recordings: the source repeated, times shifted, read as one longer session."""
    import rerun as rr

    from softtwin.replay.timeline import Timeline
    from softtwin.view.convert import convert
    from softtwin_bench.view import stretch_recording

    src = Timeline([demo_recording])
    try:
        n, dur = src.message_count, src.duration_s
        markers = sum(1 for s in src.samples() if s.key == "softtwin/f1/markers")
    finally:
        src.close()
    out = stretch_recording(demo_recording, tmp_path / "long.mcap", 3 * dur / 60)
    assert out["repeats"] >= 3
    tl = Timeline([tmp_path / "long.mcap"])
    try:
        assert tl.message_count == out["repeats"] * n
        assert tl.duration_s > (out["repeats"] - 1) * dur
        rec = rr.RecordingStream("softtwin-test")
        rec.save(str(tmp_path / "long.rrd"))
        stats = convert(tl, rec, progress=False)
        rec.flush()
    finally:
        tl.close()
    not_shown = sum(v for k, v in stats.skipped.items() if k.startswith(("no view", "not ")))
    assert stats.messages + not_shown == out["repeats"] * n
    assert markers and stats.logged["/world/f1/markers"] == out["repeats"] * markers
