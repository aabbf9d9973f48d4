"""Recorder and replayer as real processes over real Zenoh on loopback (multicast off, free ports)."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from softtwin.bus.attachment import parse_seq, unwrap_replayed
from softtwin.bus.ports import free_port
from st_helpers import run_softtwin, softtwin_cmd

pytestmark = pytest.mark.e2e
HERE = Path(__file__).parent
TYPES = {"softtwin/f1/sensors/raw": "softtwin_msgs/msg/SensorFrame",
         "softtwin/f1/markers": "softtwin_msgs/msg/MarkerSet",
         "softtwin/f1/armature": "softtwin_msgs/msg/ArmaturePose"}


def start_recorder(out: Path, port: int, *extra: str) -> subprocess.Popen:
    cmd = softtwin_cmd("record", "-o", str(out), "--no-multicast", "--listen", f"tcp/127.0.0.1:{port}",
                       "--quiet", *extra)
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def ask_when_up(session, selector: str, deadline_s: float = 60.0) -> dict:
    """The first reply of a control queryable, asking again until the process has started
    (a loaded machine takes seconds to import and listen; an early query finds no route)."""
    end = time.monotonic() + deadline_s
    while True:
        replies = [r for r in session.get(selector, timeout=5) if r.ok is not None]
        if replies:
            return json.loads(replies[0].ok.payload.to_bytes())
        assert time.monotonic() < end, f"no answer on {selector} within {deadline_s:.0f} s"
        time.sleep(0.2)


def publish(port: int, rate: float, seconds: float, wait: bool = True) -> subprocess.Popen | dict:
    proc = subprocess.Popen([sys.executable, str(HERE / "publish_streams.py"), "--connect", f"tcp/127.0.0.1:{port}",
                             "--rate", str(rate), "--seconds", str(seconds)], stdout=subprocess.PIPE, text=True)
    if not wait:
        return proc
    out, _ = proc.communicate(timeout=seconds + 60)
    assert proc.returncode == 0, out
    return json.loads(out.strip().splitlines()[-1])


def stop(proc: subprocess.Popen, sig=signal.SIGINT) -> dict:
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert "Traceback" not in err, err
    return json.loads(out.strip().splitlines()[-1])


def read_back(path: Path):
    per_key = defaultdict(list)
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            per_key[channel.topic].append((message, schema.name, decoded))
    return per_key


def test_record_1khz_three_streams_then_info_readback_and_faithful_replay(tmp_path):
    port = free_port()
    out = tmp_path / "run.mcap"
    rec = start_recorder(out, port)
    sent = publish(port, rate=1000, seconds=10)
    time.sleep(0.5)
    summary = stop(rec)
    n = sent["sent_per_key"]
    assert summary["dropped"] == 0 and summary["written"] == 3 * n, summary
    assert summary["files"] == [str(out)] and out.exists()

    info = run_softtwin("info", str(out), "--json")
    assert info.returncode == 0, info.stderr
    assert "Traceback" not in info.stderr
    assert str(n) in info.stdout

    per_key = read_back(out)
    assert set(per_key) == set(TYPES)
    for key, rows in per_key.items():
        assert [m.sequence for m, _, _ in rows] == list(range(n)), f"{key}: missing or out of order"
        assert {schema for _, schema, _ in rows} == {TYPES[key]}
        assert all(m.log_time >= m.publish_time - 50_000_000 for m, _, _ in rows)
    assert [d.sample_index for _, _, d in per_key["softtwin/f1/sensors/raw"]] == list(range(n))

    port2 = free_port()
    out2 = tmp_path / "replayed.mcap"
    rec2 = start_recorder(out2, port2, "--record-replayed")
    time.sleep(1.0)
    rep = run_softtwin("replay", str(out), "--rate", "5", "--no-multicast", "--connect", f"tcp/127.0.0.1:{port2}",
                       "--listen", f"tcp/127.0.0.1:{free_port()}", timeout=120)
    assert rep.returncode == 0, rep.stderr
    assert "lateness p50" in rep.stderr
    time.sleep(0.5)
    stop(rec2)
    again = read_back(out2)
    for key in TYPES:
        a = [(m.data, m.sequence) for m, _, _ in per_key[key]]
        b = [(m.data, m.sequence) for m, _, _ in again[key]]
        assert a == b, f"{key}: replayed payloads differ"


def test_kill_9_then_recover_keeps_everything_older_than_the_flush_bound(tmp_path):
    port = free_port()
    out = tmp_path / "crash.mcap"
    flush_s = 0.5
    rec = start_recorder(out, port, "--flush-interval", str(flush_s))
    pub = publish(port, rate=1000, seconds=7, wait=False)
    started = json.loads(pub.stdout.readline())["started_ns"]
    time.sleep(random.uniform(2.0, 5.0))
    killed_ns = time.time_ns()
    rec.send_signal(signal.SIGKILL)
    rec.wait(timeout=10)
    pub.communicate(timeout=60)
    active = tmp_path / "crash.mcap.active"
    assert active.exists() and not out.exists()

    result = run_softtwin("recover", str(active))
    assert result.returncode == 0, result.stderr
    assert out.exists()
    per_key = read_back(out)
    must_have = int((killed_ns - 2 * flush_s * 1e9 - started) / 1e6)
    assert must_have > 1000
    for key in TYPES:
        seqs = [m.sequence for m, _, _ in per_key[key]]
        assert seqs == list(range(len(seqs))), f"{key}: gap in the recovered file"
        assert len(seqs) >= must_have, f"{key}: {len(seqs)} recovered, {must_have} were older than the bound"


def test_sigterm_while_publishing_loses_nothing_received(tmp_path):
    port = free_port()
    out = tmp_path / "term.mcap"
    rec = start_recorder(out, port)
    pub = publish(port, rate=1000, seconds=4, wait=False)
    pub.stdout.readline()
    time.sleep(2.0)
    summary = stop(rec, signal.SIGTERM)
    pub.communicate(timeout=60)
    assert summary["dropped"] == 0 and summary["received"] == summary["written"] > 1000
    per_key = read_back(out)
    assert sum(len(v) for v in per_key.values()) == summary["written"]
    for key, rows in per_key.items():
        seqs = [m.sequence for m, _, _ in rows]
        assert seqs == list(range(len(seqs)))


def test_remote_control_start_split_stop_answers_after_final(tmp_path):
    import zenoh

    from softtwin.bus.session import BusConfig, open_session

    port = free_port()
    rec = start_recorder(tmp_path / "unused.mcap", port, "--idle")
    session = open_session(BusConfig(connect=(f"tcp/127.0.0.1:{port}",), listen=(), multicast=False))
    time.sleep(1.0)

    def ask(selector: str) -> dict:
        replies = list(session.get(selector, timeout=30))
        assert replies and replies[0].ok is not None, selector
        return json.loads(replies[0].ok.payload.to_bytes())

    assert ask_when_up(session, "softtwin/@ctl/recorder/status")["recording"] is False
    started = ask("softtwin/@ctl/recorder/start?name=ctl")
    assert started["ok"], started
    assert ask("softtwin/@ctl/recorder/start?name=../evil")["ok"] is False
    pub = session.declare_publisher("softtwin/f1/custom", encoding=zenoh.Encoding("application/json"))
    for i in range(20):
        pub.put(json.dumps({"i": i}))
        time.sleep(0.01)
    split = ask("softtwin/@ctl/recorder/split")
    assert split["ok"] and Path(split["finished"][0]).exists()
    for i in range(20, 30):
        pub.put(json.dumps({"i": i}))
        time.sleep(0.01)
    time.sleep(0.3)
    stopped = ask("softtwin/@ctl/recorder/stop")
    assert stopped["ok"], stopped
    files = [Path(f) for f in stopped["files"]]
    assert len(files) == 2 and all(f.exists() and not f.name.endswith(".active") for f in files)
    for f in files:
        with open(f, "rb") as fh:
            assert make_reader(fh).get_summary() is not None
    status = ask("softtwin/@ctl/recorder/status")
    assert status["recording"] is False
    session.close()
    stop(rec)
    assert not list(tmp_path.glob("../evil*"))
    from softtwin.replay.timeline import Timeline
    timeline = Timeline([tmp_path / "ctl.session.json"])
    assert [json.loads(s.payload)["i"] for s in timeline.samples()] == list(range(30))


def test_replay_pause_seek_status_over_queryables(tmp_path):
    from softtwin.bus.session import BusConfig, open_session

    port = free_port()
    out = tmp_path / "src.mcap"
    rec = start_recorder(out, port)
    publish(port, rate=500, seconds=3)
    time.sleep(0.3)
    stop(rec)

    port2 = free_port()
    session = open_session(BusConfig(listen=(f"tcp/127.0.0.1:{port2}",), multicast=False))
    got = []
    session.declare_subscriber("softtwin/f1/sensors/raw", lambda s: got.append(
        parse_seq(unwrap_replayed(s.attachment.to_bytes())[1])))
    rep = subprocess.Popen(softtwin_cmd("replay", str(out), "--paused", "--rate", "0.5", "--no-multicast", "--connect",
                                        f"tcp/127.0.0.1:{port2}", "--listen", f"tcp/127.0.0.1:{free_port()}"),
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(2.0)

    def ask(selector: str) -> dict:
        replies = list(session.get(selector, timeout=10))
        assert replies and replies[0].ok is not None, selector
        return json.loads(replies[0].ok.payload.to_bytes())

    assert ask_when_up(session, "softtwin/@ctl/replay/status")["state"] == "paused"
    assert ask("softtwin/@ctl/replay/seek?t=abc")["ok"] is False
    assert ask("softtwin/@ctl/replay/seek?t=2.0")["ok"]
    ask("softtwin/@ctl/replay/resume")
    time.sleep(1.5)
    assert ask("softtwin/@ctl/replay/status")["state"] == "playing"
    assert ask("softtwin/@ctl/replay/stop")["ok"]
    out_text, err = rep.communicate(timeout=30)
    assert rep.returncode == 0, err
    assert got, "nothing replayed"
    assert got[0] >= 900, f"seek did not start near 2.0 s (first seq {got[0]})"
    assert got == sorted(got)


def test_leftover_active_file_recovered_on_start(tmp_path):
    port = free_port()
    rec = start_recorder(tmp_path / "old.mcap", port, "--flush-interval", "0.2")
    publish(port, rate=500, seconds=2)
    time.sleep(0.6)
    rec.send_signal(signal.SIGKILL)
    rec.wait()
    assert (tmp_path / "old.mcap.active").exists()
    result = run_softtwin("record", "-o", str(tmp_path / "new.mcap"), "--duration", "0.5", "--quiet",
                          "--no-multicast", "--listen", f"tcp/127.0.0.1:{free_port()}")
    assert result.returncode == 0, result.stderr
    assert "recovered leftover old.mcap.active" in result.stderr
    assert (tmp_path / "old.mcap").exists() and not (tmp_path / "old.mcap.active").exists()
    with open(tmp_path / "old.mcap", "rb") as f:
        assert sum(1 for _ in make_reader(f).iter_messages()) > 1000


@pytest.mark.parametrize("command", ["info", "recover", "replay"])
def test_garbage_files_give_clear_errors(tmp_path, command):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(os.urandom(5000))
    args = [command, str(junk)] + (["--no-multicast"] if command == "replay" else [])
    result = run_softtwin(*args)
    assert result.returncode == 2, (result.stdout, result.stderr)
    assert "Traceback" not in result.stderr
    assert "error" in result.stderr.lower()


def test_record_refuses_hostile_output_and_existing_file(tmp_path):
    existing = tmp_path / "keep.mcap"
    existing.write_bytes(b"keep me")
    result = run_softtwin("record", "-o", str(existing), "--duration", "0.2", "--no-multicast")
    assert result.returncode == 2 and "already exists" in result.stderr
    assert existing.read_bytes() == b"keep me"
    result = run_softtwin("record", "-o", str(tmp_path / "x.txt"), "--duration", "0.2", "--no-multicast")
    assert result.returncode == 2 and ".mcap" in result.stderr
