"""The state-model dataset: pairing by stamp, targets by status, garbage and gaps, the time split,
the normalisation, and recordings that cannot be used (clear errors)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import sm_helpers  # noqa: E402

from softtwin.statemodel.dataset import (  # noqa: E402
    NO_RADIUS,
    DatasetError,
    load_series,
    series_from_messages,
    target_of,
    usual_step,
)
from softtwin.statemodel.split import Normaliser, SplitConfig, split_by_time  # noqa: E402

T0 = sm_helpers.T0_NS
MS = 1_000_000


def frame(i: int, p: float, s: float, index: int | None = None, t_ns: int | None = None) -> dict:
    return {"header": {"stamp": {"sec": 0, "nanosec": 0} | _stamp(T0 + 100 * MS * i if t_ns is None else t_ns)},
            "source": "station:emulated", "sample_index": 100 * i if index is None else index,
            "channel_names": sm_helpers.CHANNELS, "units": sm_helpers.UNITS,
            "values": np.array([i * 0.1, p, s, 0.2, 1.0])}


def _stamp(t_ns: int) -> dict:
    return {"sec": t_ns // 1_000_000_000, "nanosec": t_ns % 1_000_000_000}


def radius(i: int, k: float, status: int = 0, dt_ns: int = 0) -> dict:
    m = sm_helpers.curvature_msg(T0 + 100 * MS * i + dt_ns, "camera", k)
    if status != 0:
        m.update(status=status, radius_mm=0.0, curvature_per_mm=0.0)
    return m


def test_targets_by_status():
    assert target_of(radius(0, 0.02)) == pytest.approx(0.02)
    assert target_of(radius(0, 0.0, status=2)) == 0.0  # straight: curvature 0 is a valid target
    assert np.isnan(target_of(radius(0, 0.0, status=1)))  # no fit
    assert np.isnan(target_of(radius(0, 0.0, status=3)))  # degenerate


def test_pairing_by_stamp_and_missing_or_failed_radius():
    sensors = [frame(i, 0.1 * i, 1.0 + 0.01 * i) for i in range(6)]
    radii = [radius(0, 0.01), radius(1, 0.0, status=2), radius(2, 0.0, status=1),
             radius(4, 0.03, dt_ns=2 * MS),   # 2 ms off: still this frame's
             radius(5, 0.04, dt_ns=40 * MS)]  # 40 ms off: not this frame's
    s = series_from_messages("x", sensors, radii[::-1])  # any order
    assert len(s) == 6
    assert s.inputs[3].tolist() == pytest.approx([0.3, 1.03])
    assert np.allclose(s.curvature_per_mm, [0.01, 0.0, np.nan, np.nan, 0.03, np.nan], equal_nan=True)
    assert s.status.tolist() == [0, 2, 1, NO_RADIUS, 0, NO_RADIUS]
    assert np.isnan(s.truth_per_mm).all()
    assert s.piece.tolist() == [0] * 6


def test_garbage_frames_dropped_and_counted_gaps_start_pieces():
    sensors = [frame(i, 0.1 * i, 1.0) for i in range(24)]
    sensors[2]["values"][1] = np.nan
    sensors[4]["channel_names"] = ["board_time", "strain"]
    sensors[4]["values"] = np.array([0.4, 1.0])
    sensors[5]["values"] = np.array([0.5, 1.0])  # fewer values than names
    del sensors[16:23]                           # 7 samples lost in a row: a gap
    del sensors[8:11]                            # 3 samples lost: the state is carried on
    s = series_from_messages("x", sensors, [radius(i, 0.01) for i in range(24)])
    assert len(s) == 11
    assert sum(s.skipped.values()) == 3 and len(s.skipped) == 3, s.skipped
    # a dropped garbage frame is not a gap (the stage saw its counter), a short loss neither
    assert s.sample_index.tolist() == [0, 100, 300, 600, 700, 1100, 1200, 1300, 1400, 1500, 2300]
    assert s.piece.tolist() == [0] * 10 + [1]
    assert usual_step(np.array([0, 98, 200, 301, 400])) == 100
    assert usual_step(np.array([5])) == 1


def _series(n: int, name: str = "a", t0_i: int = 0):
    sensors = [frame(i, np.sin(i / 20), 1.0 + np.cos(i / 15)) for i in range(t0_i, t0_i + n)]
    radii = [radius(i, 0.01 + 0.005 * np.sin(i / 20)) for i in range(t0_i, t0_i + n)]
    return series_from_messages(name, sensors, radii)


def test_split_by_time_contiguous_with_gaps_and_train_only_normalisation():
    a, b = _series(600, "a"), _series(400, "b", t0_i=1000)
    cfg = SplitConfig(gap_samples=20)
    split = split_by_time([b, a], cfg)  # given out of order: put in time order
    tr, va, te = split.blocks()
    assert tr.n_samples == 700 and len(tr.pieces) == 2  # all of a, then 100 of b
    t_tr, t_va, t_te = (blk.cat("t_ns") for blk in (tr, va, te))
    assert t_tr.max() < t_va.min() and t_va.max() < t_te.min()
    assert va.n_samples == 150 - 20 and te.n_samples == 150 - 20
    # 20 frames (2 s) belong to no block at each boundary
    assert (t_va.min() - t_tr.max()) == 21 * 100 * MS and (t_te.min() - t_va.max()) == 21 * 100 * MS
    norm = Normaliser.fit(tr)
    x = np.concatenate([p.inputs for p in tr.pieces])
    assert norm.input_mean == pytest.approx(tuple(x.mean(axis=0)))
    z = norm.inputs(x)
    assert np.allclose(z.mean(axis=0), 0, atol=1e-9) and np.allclose(z.std(axis=0), 1)
    assert norm.target(np.array([norm.target_mean])) == pytest.approx([0.0])


def test_too_few_samples_and_bad_split_settings():
    with pytest.raises(DatasetError, match="too few samples: the train block"):
        split_by_time([_series(150)])
    with pytest.raises(DatasetError, match="no usable sensor frames"):
        split_by_time([series_from_messages("x", [], [])])
    with pytest.raises(ValueError):
        SplitConfig(train_fraction=0.9, validation_fraction=0.2)
    flat = series_from_messages("x", [frame(i, 1.0, 1.0) for i in range(600)], [radius(i, 0.01) for i in range(600)])
    with pytest.raises(DatasetError, match="constant"):
        Normaliser.fit(split_by_time([flat]).train)


def test_load_series_from_a_recording(tmp_path):
    sensors, radii, truths = sm_helpers.simulate(30.0, seed=2)
    path = sm_helpers.write_session(tmp_path / "s.mcap", sensors, radii, truths)
    s = load_series(path)
    assert len(s) == len(sensors) == 300
    assert np.isfinite(s.truth_per_mm).all()
    ok = np.isfinite(s.curvature_per_mm)
    assert 0.9 * len(s) < ok.sum() < len(s)  # a few failed fits
    assert np.allclose(s.curvature_per_mm[ok], s.truth_per_mm[ok], rtol=0.06, atol=1e-9)
    assert s.piece.max() == 0


def test_recordings_that_cannot_be_used_say_why(tmp_path):
    with pytest.raises(DatasetError, match="no such file"):
        load_series(tmp_path / "nope.mcap")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"definitely not mcap" * 100)
    with pytest.raises(DatasetError, match="not an MCAP file|not a readable"):
        load_series(junk)
    sensors, radii, _ = sm_helpers.simulate(5.0, seed=1)
    no_cam = sm_helpers.write_session(tmp_path / "nocam.mcap", sensors, [])
    with pytest.raises(DatasetError, match="no camera/radius"):
        load_series(no_cam)
    no_sensors = sm_helpers.write_session(tmp_path / "nosens.mcap", [], radii)
    with pytest.raises(DatasetError, match="no sensors/raw"):
        load_series(no_sensors)
    two = tmp_path / "two"
    two.mkdir()
    sm_helpers.write_session(two / "a.mcap", sensors, radii, robot="flex1")
    with pytest.raises(DatasetError, match="robot 'other'"):
        load_series(two / "a.mcap", robot="other")


def test_undecodable_payloads_are_counted_and_several_robots_need_a_choice(tmp_path):
    from softtwin import keys
    from softtwin.msgs import SchemaRegistry
    from softtwin.record.writer import Received, SessionWriter, WriterConfig

    sensors, radii, _ = sm_helpers.simulate(3.0, seed=4)
    reg = SchemaRegistry.default()
    w = SessionWriter(WriterConfig(output=tmp_path / "mixed.mcap", fsync=False), reg, "sid", {})
    for robot in ("flex1", "flex2"):
        for stream, msgs in (("sensors/raw", sensors), ("camera/radius", radii)):
            type_name = keys.stream(stream).type_name
            for i, m in enumerate(msgs):
                t = T0 + 100 * MS * i
                payload = reg.encode(type_name, m) if i != 5 else b"\x00\x01 not CDR"
                w.write(Received(t + (1 if stream == "sensors/raw" else 2), keys.data_key(robot, stream), payload,
                                 reg.zenoh_encoding(type_name), None, t))
    w.finish({})
    with pytest.raises(DatasetError, match="several robots.*--robot"):
        load_series(tmp_path / "mixed.mcap")
    s = load_series(tmp_path / "mixed.mcap", robot="flex2")
    assert len(s) == len(sensors) - 1
    assert s.skipped == {"sensors/raw: undecodable": 1, "camera/radius: undecodable": 1}
    # frame 5 and its radius are the lost ones: every other frame keeps its radius
    assert s.sample_index[5] == sensors[6]["sample_index"] and (s.status != NO_RADIUS).all()
