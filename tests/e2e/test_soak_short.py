"""`softtwin bench soak` for ~15 s with 2 robots and a split every 5 s, in both layouts: the mechanics
of the long soak.

Real processes (per robot one `softtwin run`, or source, ffnn, shape, skin stages; recorder, gateway,
mosquitto), no multicast, free loopback ports. Checked: every split readable by the reference reader
and `softtwin info`, the session one timeline, no drop anywhere, every pose's stamp read by the
counting subscriber, RSS samples of every process. No timing thresholds.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pytest

from softtwin_bench.soak import format_soak
from st_helpers import run_softtwin

pytestmark = pytest.mark.skipif(shutil.which("mosquitto") is None and not Path("/usr/sbin/mosquitto").exists(),
                                reason="needs mosquitto (apt-get install mosquitto)")


@pytest.mark.parametrize("layout, per_process, kinds, bare_s", [("robot", 2, ("run",), 3),
                                                              ("stage", 1, ("source", "ffnn", "shape", "skin"), 0)])
def test_short_soak_splits_timeline_no_drops(tmp_path, layout, per_process, kinds, bare_s):
    """The robot layout with both robots in one `softtwin run` (one pipeline each), then its bare reference."""
    work = tmp_path / "soak"
    p = run_softtwin("bench", "soak", "--minutes", str(15 / 60), "--robots", "2", "--split-minutes", str(5 / 60),
                     "--rss-period", "1", "--warmup", "2", "--layout", layout, "--robots-per-process",
                     str(per_process), "--bare-seconds", str(bare_s), "--keep", str(work), "--json", timeout=400)
    assert p.returncode == 0, p.stderr[-2000:]
    r = json.loads(p.stdout)
    assert r["config"]["layout"] == layout
    assert f"layout {layout} (" in format_soak(r)
    if bare_s:
        _check_bare(r)
    else:
        assert "bare" not in r and "bare libraries" not in format_soak(r)

    splits = r["splits"]
    assert len(splits) >= 3, [s["path"] for s in splits]  # 15 s + start-up at 5 s per split
    for s in splits:
        assert s["readable"], s
        assert s["info_ok"] and s["info_messages"] == s["messages_read"] == s["messages_stated"], s
    on_disk = sorted(work.glob("soak-[0-9][0-9][0-9][0-9].mcap"))
    assert [Path(s["path"]) for s in splits] == on_disk
    assert not list(work.glob("*.active"))

    tl = r["timeline"]
    assert tl["files"] == len(splits)
    assert tl["count_matches"] and tl["monotonic"], tl
    assert tl["messages_replayed"] == tl["messages_stated"] - tl["latched_repeats"]
    assert tl["messages_stated"] == sum(s["messages_read"] for s in splits)
    assert r["session_info"]["message_count"] == tl["messages_stated"]

    d = r["drops"]
    assert d["total"] == 0, json.dumps({k: v for k, v in d.items() if k != "per_robot"})
    assert d["sequence_gaps"] == 0 and d["recorder_dropped"] == 0 and d["mqtt_lost"] == 0
    assert len(d["per_robot"]) == 2
    for row in d["per_robot"].values():
        assert row["source"]["out"] > 0 and row["skin"]["out"] > 0
        assert row["gateway"]["mqtt_received"] == row["gateway"]["sent"] == row["shape"]["out"]
        assert row["source"]["recorded"] >= row["source"]["out"]
        assert row["ffnn"]["in"] == row["source"]["out"] and row["skin"]["in"] == row["shape"]["out"]
    lat = r["mqtt_latency"]
    assert lat["unparsed"] == 0 and lat["slow_parsed"] == 0 and lat["p50_ms"] > 0, lat
    assert r["source_rate_hz"]["median"] > 0
    assert "footage" not in r["stage_summaries"], "no camera, no footage stage (`run --stages`)"

    mem = r["memory"]
    robots = sorted(d["per_robot"])
    expected = ({f"{robots[0]}+1/run"} if per_process == 2 else
                {f"{robot}/{kind}" for robot in robots for kind in kinds})
    assert expected | {"recorder", "gateway", "mosquitto", "bench"} == set(mem)
    for label, m in mem.items():
        assert m["samples"] == r["memory_samples"] >= 10, (label, m)
        assert m["first_mib"] > 0 and m["last_mib"] > 0, (label, m)
    logs = {p.name for p in (work / "logs").glob("*.log")}
    assert {"recorder.log", *(f"{label.replace('/', '_')}.log" for label in expected)} == logs


def test_soak_bad_arguments_are_one_line_errors(tmp_path):
    p = run_softtwin("bench", "soak", "--minutes", "0", timeout=60)
    assert p.returncode == 2 and "minutes must be positive" in p.stderr and "Traceback" not in p.stderr
    p = run_softtwin("bench", "soak", "--robots", "0", timeout=60)
    assert p.returncode == 2 and "robots must be 1..50" in p.stderr and "Traceback" not in p.stderr


def test_soak_with_a_model_that_is_not_onnx_fails_cleanly(tmp_path):
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not an onnx model")
    p = run_softtwin("bench", "soak", "--minutes", "0.1", "--robots", "1", "--model", str(bad), timeout=300)
    assert p.returncode == 2, p.stderr[-1000:]
    assert "softtwin: error:" in p.stderr and "not a valid ONNX model" in p.stderr and "Traceback" not in p.stderr
    robot = re.search(r"(soak\d+-r00)/run exited", p.stderr).group(1)
    left = []
    for cmdline in Path("/proc").glob("[0-9]*/cmdline"):
        try:
            if f"--robot\0{robot}\0".encode() in cmdline.read_bytes():
                left.append(cmdline.parent.name)
        except OSError:
            continue
    assert not left, f"stage processes of {robot} left running: {left}"


def _check_bare(r: dict) -> None:
    """The bare reference ran its real processes: every robot's streams published, recorded and relayed."""
    bare, ratios = r["bare"], r["bare_ratios"]
    assert bare["robots"] == 2 and bare["source_rate_hz"]["min"] > 0
    assert {"sensors/raw", "truth/state", "markers", "spline", "armature", "mesh"} <= set(bare["streams"])
    assert all(n > 0 for n in bare["payload_bytes"].values())
    assert bare["recorded"] > 0 and bare["relayed"] > 0 and 0 < bare["mqtt_received"] <= bare["relayed"]
    assert all(bare["cores"][role] > 0 for role in ("publisher", "recorder", "relay"))
    assert ratios["run"] == pytest.approx(r["cpu_cores_by_kind"]["run"] / bare["cores"]["publisher"])
    assert ratios["source_rate"] == pytest.approx(r["source_rate_hz"]["median"] / bare["source_rate_hz"]["median"])
    assert "bare libraries, same streams" in format_soak(r)
