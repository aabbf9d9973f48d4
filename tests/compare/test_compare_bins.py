"""Errors by difficulty from the virtual actuator's truth/state: which frame goes in which bin."""

import json

import numpy as np

from softtwin.compare.bins import BINS, StateTrack, bin_scores, calibrated_unit, difficulty_masks
from softtwin.profiles import load_profile
from softtwin.sim.actuator import VirtualActuator
from softtwin.sim.profile_config import sim_config
from softtwin.sources.live import STATE_CHANNELS, TruthMessages

MS = 1_000_000


def _state(rows, unit=2018):
    """rows: (t_ms, contact, load_n, bend_fraction[, unit])."""
    t = np.array([r[0] * MS for r in rows], dtype=np.int64)
    v = np.array([[r[1], 0.2 * r[1], r[2], r[3], 23.0, r[4] if len(r) > 4 else unit] for r in rows],
                 dtype=np.float64)
    return StateTrack(t, list(STATE_CHANNELS), v)


def test_frames_go_to_the_bin_of_the_nearest_state_within_the_gap():
    state = _state([(0, 0, 0.0, 0.1), (10, 1, 0.0, 0.9), (20, 0, 0.2, 0.5), (30, 1, 0.3, 0.2)])
    t = np.array([1, 9, 21, 29, 200], dtype=np.int64) * MS
    m = difficulty_masks(state, t, max_gap_ns=5 * MS)
    assert m["free"].tolist() == [True, False, False, False, False]
    assert m["contact"].tolist() == [False, True, False, True, False]   # contact wins over a load
    assert m["load"].tolist() == [False, False, True, False, False]
    assert m["extreme"].tolist() == [False, True, False, False, False]
    assert not any(mask[-1] for mask in m.values())                    # 200 ms: no state near it


def test_bin_scores_only_for_bins_with_frames():
    state = _state([(0, 0, 0.0, 0.1), (10, 1, 0.0, 0.2)])
    t = np.array([0, 10], dtype=np.int64) * MS
    err = np.array([[1.0, 1.0], [3.0, 3.0]])
    scores = bin_scores(err, difficulty_masks(state, t, 5 * MS))
    assert set(scores) == {"free", "contact"} and set(scores) <= set(BINS)
    assert scores["free"]["rmse"] == 1.0 and scores["contact"]["rmse"] == 3.0 and scores["contact"]["frames"] == 1


def test_no_state_no_bins():
    empty = StateTrack(np.zeros(0, dtype=np.int64), list(STATE_CHANNELS), np.zeros((0, len(STATE_CHANNELS))))
    assert difficulty_masks(empty, np.array([1, 2]), 5 * MS) == {}


def test_the_truth_state_message_reports_contact_load_and_bend():
    profile = load_profile("bellows-finger")
    act = VirtualActuator(profile, seed=3)
    truth = TruthMessages(profile)
    seen = {"contact": False, "load": False}
    for i in range(3000):
        s = act.step_auto(0.01, t_ns=i * 10 * MS)
        msg = truth(s)["truth/state"]
        assert list(msg["channel_names"]) == list(STATE_CHANNELS)
        contact, force, load, bend, temp, unit = msg["values"]
        assert unit == 2018                      # the profile's own print
        assert contact == (1.0 if s.contact else 0.0) and force >= 0 and load >= 0 and 0 <= bend <= 1.2
        assert 15 < temp < 40
        seen["contact"] |= bool(contact)
        seen["load"] |= load > 0
    assert seen == {"contact": True, "load": True}


def test_garbage_truth_state_is_counted_and_left_out(tmp_path):
    """Undecodable payloads and a state whose channels change are skipped and counted; the rest is read."""
    from softtwin import keys, msgs
    from softtwin.compare.tracks import load_tracks
    from softtwin.record.writer import Received, SessionWriter, WriterConfig

    profile = load_profile("bellows-finger")
    reg = msgs.SchemaRegistry.default()
    truth = TruthMessages(profile)
    act = VirtualActuator(profile, seed=1)
    path = tmp_path / "state.mcap"
    writer = SessionWriter(WriterConfig(output=path, fsync=False), reg, "sid", {"profile": profile.name, "robot": "f1"},
                           [])
    enc = reg.zenoh_encoding(msgs.SENSOR_FRAME)
    key = keys.data_key("f1", "truth/state")
    for i in range(20):
        t = 1_000_000_000 + i * 10 * MS
        state = truth(act.step_auto(0.01, t_ns=t))["truth/state"]
        if i == 5:
            payload = b"\x00\x01garbage"
        elif i == 7:
            payload = reg.encode(msgs.SENSOR_FRAME, {**state, "channel_names": ["contact"], "units": ["1"],
                                                     "values": np.array([1.0])})
        else:
            payload = reg.encode(msgs.SENSOR_FRAME, state)
        writer.write(Received(t + 1000, key, payload, enc, None, t + 500))
    writer.finish({})
    tracks = load_tracks([path], "f1")
    assert len(tracks.state) == 18 and tracks.state.channels == list(STATE_CHANNELS)
    assert tracks.skipped["undecodable truth/state"] == 2


def test_frames_of_another_print_than_the_calibrated_one_are_binned_apart():
    state = _state([(0, 0, 0.0, 0.1, 2018), (10, 1, 0.0, 0.2, 7), (20, 0, 0.0, 0.2, 7)])
    t = np.array([0, 10, 20], dtype=np.int64) * MS
    m = difficulty_masks(state, t, 5 * MS, calibrated_unit=2018)
    assert m["other_unit"].tolist() == [False, True, True]
    assert "other_unit" not in difficulty_masks(state, t, 5 * MS)          # calibrated unit unknown: no such bin
    assert not difficulty_masks(_state([(0, 0, 0.0, 0.1)]), t[:1], 5 * MS, calibrated_unit=2018)["other_unit"].any()


def test_the_calibrated_unit_comes_from_the_model_card_and_garbage_names_none():
    card = {"dataset": {"meta": {"unit_seed": 2018}}}
    assert calibrated_unit({"net.onnx": b"\x00", "net.card.json": json.dumps(card).encode()}) == 2018
    assert calibrated_unit({}) is None
    assert calibrated_unit({"net.card.json": b"{not json"}) is None
    assert calibrated_unit({"net.card.json": b"[1, 2]"}) is None
    assert calibrated_unit({"net.card.json": json.dumps({"dataset": {"meta": {"unit_seed": "x"}}}).encode()}) is None
    assert calibrated_unit({"net.card.json": json.dumps({"dataset": {"meta": {"unit_seed": True}}}).encode()}) is None


def test_another_print_says_so_in_its_truth_state():
    profile = load_profile("bellows-finger")
    act = VirtualActuator(profile, seed=0, config=sim_config(profile).for_unit(7))
    s = act.step_auto(0.01, t_ns=0)
    assert TruthMessages(profile)(s)["truth/state"]["values"][-1] == 7.0
