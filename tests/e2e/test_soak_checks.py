"""The soak benchmark's verdicts on known inputs: memory growth, sequence gaps, drop counting, bad files,
`softtwin run` summaries judged like the stage layout's, and the counting subscriber's stamp and latency."""

from __future__ import annotations

import json

import numpy as np
import pytest

from softtwin import keys
from softtwin.gateway.formats import armature_json
from softtwin_bench.procs import LATENCY_BIN_NS, LATENCY_BINS, armature_stamp_ns, latency_percentiles_ms
from softtwin_bench.soak import SoakConfig, available_mib, cpu_by_kind, rss_kib
from softtwin_bench.soak_checks import SequenceTally, drop_report, read_split_file, rss_growth, split_run_summaries


def test_rss_growth_compares_medians_of_the_windows():
    t = [float(k) for k in range(0, 100)]
    rss = [1000] * 10 + [2000] * 30 + [2000] * 30 + [2100] * 30  # warm-up jump, then +5 % at the end
    g = rss_growth(t, rss, warmup_s=10, window_s=30)
    assert g["first_mib"] == pytest.approx(2000 / 1024)
    assert g["last_mib"] == pytest.approx(2100 / 1024)
    assert g["growth_pct"] == pytest.approx(5.0)
    one_spike = [2000] * 100
    one_spike[95] = 9000
    assert rss_growth(t, one_spike, warmup_s=10, window_s=30)["growth_pct"] == pytest.approx(0.0)
    assert rss_growth([], [], 0, 10)["samples"] == 0


def test_sequence_tally_counts_interior_gaps_and_head_apart():
    tally = SequenceTally()
    for sq in (3, 4, 5, 8, 9, 9, 10):
        tally.add("a", sq)
    for sq in (1, 2, 3):
        tally.add("b", sq)
    tally.add("latched", 0)
    s = tally.summary()
    assert s["gaps"] == 2 and s["gaps_by_key"] == {"a": 2}
    assert s["head_missed"] == 2 and s["reordered"] == 1
    assert s["messages"] == 11 and s["keys"] == 3


def _summaries(robot, out=100, ffnn_in=100, gw_sent=100, rec_dropped=0):
    stage = {"dropped": 0, "decode_errors": 0, "step_errors": 0}
    return {"source": {f"{robot}/source": {**stage, "in": out, "out": out}},
            "ffnn": {f"{robot}/ffnn": {**stage, "in": ffnn_in, "out": 90}},
            "shape": {f"{robot}/shape": {**stage, "in": 90, "out": 90}},
            "skin": {f"{robot}/skin": {**stage, "in": 90, "out": 9}},
            "gateway": {"robots": {robot: {"in": 90, "sent": gw_sent, "undecodable": 0, "invalid_pose": 0,
                                           "mqtt": {"dropped_disconnected": 0}}}},
            "recorder": {"dropped": rec_dropped}}


def _timeline(robot, gaps=0):
    counts = {keys.data_key(robot, "sensors/raw"): 100, keys.data_key(robot, "markers"): 90,
              keys.data_key(robot, "armature"): 90, keys.data_key(robot, "mesh"): 9}
    return {"per_key_count": counts, "sequences": {"gaps": gaps, "reordered": 0, "head_missed": 0}}


def test_drop_report_zero_when_everything_arrived():
    d = drop_report(["r1"], _summaries("r1"), {"r1": 100}, _timeline("r1"), {}, keys.data_key)
    assert d["total"] == 0 and d["mqtt_lost"] == 0 and d["outputs_not_received"] == 0


@pytest.mark.parametrize("change, field, expected", [
    (dict(ffnn_in=97), "outputs_not_received", 3),  # source -> ffnn lost 3
    (dict(rec_dropped=4), "recorder_dropped", 4),
    (dict(gw_sent=100), "mqtt_lost", 5),  # the subscriber got 95 of 100 sent
])
def test_drop_report_counts_each_loss(change, field, expected):
    d = drop_report(["r1"], _summaries("r1", **change), {"r1": 95 if field == "mqtt_lost" else 100},
                    _timeline("r1"), {}, keys.data_key)
    assert d[field] == expected and d["total"] >= expected


def test_drop_report_counts_recording_gaps_and_unrecorded_outputs():
    tl = _timeline("r1", gaps=7)
    tl["per_key_count"][keys.data_key("r1", "markers")] = 80
    d = drop_report(["r1"], _summaries("r1"), {"r1": 100}, tl, {}, keys.data_key)
    assert d["sequence_gaps"] == 7 and d["outputs_not_recorded"] == 10 and d["total"] == 17


def _run_summaries(robot, ffnn_in=100):
    """What `softtwin run` prints: one entry per stage (the idle footage one too) and the source's."""
    split = _summaries(robot, ffnn_in=ffnn_in)
    doc = {layer: split[layer][f"{robot}/{layer}"] for layer in ("ffnn", "shape", "skin", "source")}
    doc["footage"] = {"in": 0, "out": 0, "dropped": 0, "decode_errors": 0, "step_errors": 0}
    return {f"{robot}/run": doc}


def test_run_summaries_are_judged_like_the_stage_layout():
    split = split_run_summaries(_run_summaries("r1"))
    assert set(split) == {"source", "ffnn", "shape", "skin", "footage"}
    assert split["ffnn"]["r1/ffnn"]["in"] == 100
    both = {**_summaries("r1"), **split}
    d = drop_report(["r1"], both, {"r1": 100}, _timeline("r1"), {}, keys.data_key)
    assert d["total"] == 0
    # inside one process: ffnn took in 97 of the source's 100
    both = {**_summaries("r1"), **split_run_summaries(_run_summaries("r1", ffnn_in=97))}
    d = drop_report(["r1"], both, {"r1": 100}, _timeline("r1"), {}, keys.data_key)
    assert d["outputs_not_received"] == 3
    gone = split_run_summaries({"r2/run": {"error": "exit -9, no summary"}})
    assert gone["source"]["r2/source"] == {"error": "exit -9, no summary"}


def test_drop_report_counts_unparsed_poses():
    d = drop_report(["r1"], _summaries("r1"), {"r1": 100}, _timeline("r1"), {}, keys.data_key, mqtt_unparsed=2)
    assert d["mqtt_unparsed"] == 2 and d["total"] == 2


def test_armature_stamp_without_parsing_matches_json():
    rng = np.random.default_rng(1)
    for stamp_ns in (1_765_000_000_123_456_789, 5, 4_000_000_000 * 10**9 - 1):
        js = armature_json(7, stamp_ns, "base", ["b0", "b1"], rng.normal(size=(2, 3)), rng.normal(size=(2, 4)))
        st = json.loads(js)["header"]["stamp"]
        assert armature_stamp_ns(js) == st["secs"] * 1_000_000_000 + st["nsecs"] == stamp_ns
    assert armature_stamp_ns(b'{"header":{"stamp":{"nsecs":1,"secs":2}}}') is None  # other order: full parse
    assert armature_stamp_ns(b"not json") is None


def test_latency_percentiles_of_the_histogram():
    hist = [0] * LATENCY_BINS
    assert latency_percentiles_ms(hist)["p50_ms"] != latency_percentiles_ms(hist)["p50_ms"]  # NaN when empty
    hist[20] = 98  # 1.0-1.05 ms
    hist[100] = 2  # 5.0-5.05 ms
    p = latency_percentiles_ms(hist)
    assert p["p50_ms"] == pytest.approx(20.5 * LATENCY_BIN_NS / 1e6)
    assert p["p99_ms"] == pytest.approx(100.5 * LATENCY_BIN_NS / 1e6)


def test_drop_report_survives_missing_summaries():
    d = drop_report(["r1"], {"recorder": {"error": "exit -9, no summary"}}, {}, {}, {}, keys.data_key)
    assert d["recorder_error"] == "exit -9, no summary" and d["per_robot"]["r1"]["source"]["out"] == 0


def test_read_split_file_garbage_and_missing(tmp_path):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 50)
    r = read_split_file(bad)
    assert r["readable"] is False and r["error"]
    text = tmp_path / "text.mcap"
    text.write_text("hello")
    assert read_split_file(text)["readable"] is False
    r = read_split_file(tmp_path / "missing.mcap")
    assert r["readable"] is False and "FileNotFoundError" in r["error"]


def test_soak_config_validates():
    with pytest.raises(ValueError, match="minutes"):
        SoakConfig(minutes=-1)
    with pytest.raises(ValueError, match="robots"):
        SoakConfig(robots=0)
    with pytest.raises(ValueError, match="warmup"):
        SoakConfig(warmup_s=-5)
    with pytest.raises(ValueError, match="min_available_mib"):
        SoakConfig(min_available_mib=-1)
    with pytest.raises(ValueError, match="layout must be robot or stage"):
        SoakConfig(layout="process")
    assert SoakConfig().effective_window_s == 300.0
    assert SoakConfig(minutes=1, warmup_s=0).effective_window_s == 20.0


def test_cpu_by_kind_sums_cores_per_kind():
    cpu = {"r1/ffnn": [1.0, 3.0], "r2/ffnn": [0.0, 1.0], "recorder": [5.0, 6.0], "gone": [1.0, float("nan")]}
    assert cpu_by_kind([0.0, 2.0], cpu) == {"ffnn": 1.5, "recorder": 0.5}


def test_proc_readings_of_this_process_and_of_a_gone_one():
    import os
    import subprocess

    assert rss_kib(os.getpid()) > 0
    assert 0 < available_mib() < float("inf")
    p = subprocess.Popen(["true"])
    p.wait()
    assert rss_kib(p.pid) is None


def test_run_processes_of_several_robots_are_judged_per_robot():
    from softtwin_bench.soak import run_groups
    from softtwin_bench.soak_checks import per_robot_run_summaries

    assert run_groups(["a", "b", "c", "d", "e"], 2) == [["a", "b"], ["c", "d"], ["e"]]
    counters = {"source": {"out": 5}, "ffnn": {"in": 5, "out": 5}}
    runs = {"a+1/run": {"a": counters, "b": counters}, "c/run": counters, "d+1/run": {"error": "exit 1, no summary"},
            "f+1/run": {"f": counters}}
    robots_of = {"a+1/run": ["a", "b"], "c/run": ["c"], "d+1/run": ["d", "e"], "f+1/run": ["f", "g"]}
    out = per_robot_run_summaries(runs, robots_of)
    assert out["a/run"] == out["b/run"] == out["c/run"] == counters
    assert out["d/run"]["error"] == out["e/run"]["error"] == "exit 1, no summary"
    assert out["g/run"] == {"error": "no summary for g"}
    assert split_run_summaries(out)["ffnn"]["b/ffnn"] == {"in": 5, "out": 5}


def test_several_robots_per_process_only_with_the_robot_layout():
    SoakConfig(robots_per_process=5)
    with pytest.raises(ValueError, match="robots_per_process"):
        SoakConfig(robots_per_process=2, layout="stage")
    with pytest.raises(ValueError, match="robots_per_process"):
        SoakConfig(robots_per_process=0)


def test_rss_max_per_split_period_and_the_default_warmup():
    from softtwin_bench.soak_checks import rss_max_by_period

    t = [0.0, 5.0, 10.0, 15.0, 20.0, 25.0]
    assert rss_max_by_period(t, [1024, 2048, 3072, 3072, 4096, 1024], 10.0) == [2.0, 3.0, 4.0]
    assert SoakConfig(minutes=30, split_minutes=5).effective_warmup_s == 360.0
    assert SoakConfig(minutes=3, split_minutes=5).effective_warmup_s == 60.0  # a third of a short run
    assert SoakConfig(minutes=30, warmup_s=20).effective_warmup_s == 20.0


def test_bare_ratios_are_ours_over_the_bare_libraries():
    from softtwin_bench.bare_soak import bare_ratios

    bare = {"cores": {"publisher": 0.2, "recorder": 0.25, "relay": 0.1}, "source_rate_hz": {"median": 100.0}}
    r = bare_ratios({"run": 0.9, "recorder": 0.5, "gateway": 0.3, "bench": 0.1}, 90.0, bare)
    assert r == pytest.approx({"run": 4.5, "recorder": 2.0, "gateway": 3.0, "source_rate": 0.9})
    none = bare_ratios({}, 90.0, {"cores": {"publisher": 0.0, "recorder": 0.2, "relay": 0.1},
                                  "source_rate_hz": {"median": 0.0}})
    assert none == {"run": None, "recorder": None, "gateway": None, "source_rate": None}
    with pytest.raises(ValueError):
        SoakConfig(bare_seconds=-1)
