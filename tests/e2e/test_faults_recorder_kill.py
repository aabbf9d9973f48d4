"""Fault: the recorder's process killed (SIGKILL) mid-recording and started again with the same output.

The restarted `softtwin record` recovers the `.active` file it finds, then continues
the SAME session in its next split (same session id, split index 1, the manifest listing
both files), and the samples the crash cost are counted as sequence gaps. The session
reads as one timeline across the crash: every sequence number once, in order, and the
recorded samples plus the counted gaps make up everything the publisher sent between
the first and the last recorded sample.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import pytest
from mcap.reader import make_reader

from softtwin.bus.ports import free_port
from softtwin.mcapio.sessions import session_files
from softtwin.replay.timeline import Timeline
from st_helpers import run_softtwin, softtwin_cmd

pytestmark = pytest.mark.e2e
HERE = Path(__file__).parent
RATE_HZ = 100
SENSORS = "softtwin/f1/sensors/raw"


def _recorder(out: Path, port: int) -> subprocess.Popen:
    return subprocess.Popen(softtwin_cmd("record", "softtwin/f1/**", "-o", str(out), "--flush-interval", "0.2",
                                         "--no-multicast", "--listen", f"tcp/127.0.0.1:{port}"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_line(proc: subprocess.Popen, contains: str, timeout_s: float = 120) -> list[str]:
    """Stderr lines up to the first one containing `contains` (the recorder prints a few at start)."""
    lines: list[str] = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line:
            break
        lines.append(line.rstrip("\n"))
        if contains in line:
            return lines
    raise AssertionError(f"no {contains!r} from the recorder: {lines} (exit {proc.poll()})")


def _session_record(path: Path) -> dict[str, str]:
    with open(path, "rb") as f:
        for md in make_reader(f).iter_metadata():
            if md.name == "softtwin.session":
                return dict(md.metadata)
    return {}


def _stats(path: Path) -> dict[str, str]:
    with open(path, "rb") as f:
        for md in make_reader(f).iter_metadata():
            if md.name == "softtwin.stats":
                return dict(md.metadata)
    return {}


def _grow(path: Path, min_bytes: int, timeout_s: float = 60) -> None:
    deadline = time.monotonic() + timeout_s
    while not (path.exists() and path.stat().st_size >= min_bytes):
        assert time.monotonic() < deadline, f"{path} did not grow to {min_bytes} bytes"
        time.sleep(0.1)


def test_recorder_killed_and_restarted_continues_the_session_in_a_new_split(tmp_path):
    out = tmp_path / "rec" / "crash.mcap"
    port = free_port()
    first = _recorder(out, port)
    _wait_line(first, "Ctrl-C to stop")
    publisher = subprocess.Popen([sys.executable, str(HERE / "publish_streams.py"),
                                  "--connect", f"tcp/127.0.0.1:{port}",
                                  "--rate", str(RATE_HZ), "--seconds", "600", "--wait-match", "60"],
                                 stdout=subprocess.PIPE, text=True)
    second = None
    try:
        active = out.with_name(out.name + ".active")
        _grow(active, 64 * 1024)
        time.sleep(1.0)  # several flush intervals on disk
        first.send_signal(signal.SIGKILL)
        first.wait(timeout=30)
        assert active.exists() and not out.exists()

        second = _recorder(out, port)
        lines = _wait_line(second, "Ctrl-C to stop")
        assert any(ln.startswith("recovered leftover crash.mcap.active -> crash.mcap") for ln in lines), lines
        assert any(ln.startswith("continuing unfinished session ") and "split 1" in ln for ln in lines), lines
        split1 = out.with_name("crash-0001.mcap")
        _grow(split1.with_name(split1.name + ".active"), 32 * 1024)
        time.sleep(1.0)
    finally:
        if second is not None:
            second.send_signal(signal.SIGINT)
        publisher.kill()
        publisher.wait(timeout=30)
    rec_out, rec_err = second.communicate(timeout=60)
    assert second.returncode == 0, rec_err
    assert "Traceback" not in rec_err
    summary = json.loads(rec_out.strip().splitlines()[-1])
    assert summary["error"] is None and summary["files"][-1] == str(split1), summary

    # one session, two splits, tied by the manifest
    manifest = json.loads(out.with_name("crash.session.json").read_text())
    assert manifest["files"] == ["crash.mcap", "crash-0001.mcap"] and manifest["finished"] is True, manifest
    s0, s1 = _session_record(out), _session_record(split1)
    assert s0["session_id"] == s1["session_id"] == manifest["session_id"]
    assert (s0["split_index"], s1["split_index"]) == ("0", "1")
    assert s1["resumed_at_split"] == "1" and "resumed_at_split" not in s0
    assert session_files(out.with_name("crash.session.json")) == [out, split1]

    # one timeline across the crash: every sequence number once and in order, the gap counted
    per_file = {}
    for path in (out, split1):
        with open(path, "rb") as f:
            per_file[path] = [m.sequence for _, c, m in make_reader(f).iter_messages(topics=[SENSORS])]
    before, after = per_file[out], per_file[split1]
    assert before and after and before == sorted(before) and after == sorted(after)
    assert after[0] > before[-1], "the new split repeats samples of the crashed one"
    timeline = Timeline([out.with_name("crash.session.json")])
    try:
        seqs = defaultdict(list)
        last_log = 0
        for sample in timeline.samples():
            assert sample.log_time_ns >= last_log
            last_log = sample.log_time_ns
            seqs[sample.key].append(sample.sequence)
    finally:
        timeline.close()
    assert seqs[SENSORS] == before + after
    stats = _stats(split1)
    lost = after[0] - before[-1] - 1
    assert lost > 0, "the crash cost no sample? the publisher runs at 100 Hz"
    assert int(stats[f"sequence_gap.{SENSORS}"]) == lost, stats
    interior = sum(b - a - 1 for seq in (before, after) for a, b in zip(seq, seq[1:]))
    assert interior == 0, "samples lost while a recorder was running"
    assert len(before) + len(after) + lost == after[-1] - before[0] + 1

    info = run_softtwin("info", str(out.with_name("crash.session.json")), "--json")
    assert info.returncode == 0, info.stderr
    doc = json.loads(info.stdout)
    assert [Path(f["path"]).name for f in doc["files"]] == ["crash.mcap", "crash-0001.mcap"]
    assert all(f["finalized"] for f in doc["files"])
    assert doc["stats"]["sequence_gaps_total"] >= lost
    text = run_softtwin("info", str(out.with_name("crash.session.json"))).stdout
    assert "sequence gaps (samples lost before the recorder)" in text and SENSORS in text


def test_a_finished_session_is_never_continued(tmp_path):
    out = tmp_path / "done.mcap"
    rec = run_softtwin("record", "softtwin/f1/**", "-o", str(out), "--duration", "0.5", "--quiet",
                       "--no-multicast", "--listen", f"tcp/127.0.0.1:{free_port()}")
    assert rec.returncode == 0, rec.stderr
    again = run_softtwin("record", "softtwin/f1/**", "-o", str(out), "--duration", "0.5", "--quiet",
                         "--no-multicast", "--listen", f"tcp/127.0.0.1:{free_port()}")
    assert again.returncode != 0 and "already exists" in again.stderr and "Traceback" not in again.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["done.mcap"]


def test_a_garbage_file_under_the_session_name_is_refused_not_continued(tmp_path):
    out = tmp_path / "junk.mcap"
    out.write_bytes(b"not an mcap file at all")
    rec = run_softtwin("record", "softtwin/f1/**", "-o", str(out), "--duration", "0.5", "--quiet",
                       "--no-multicast", "--listen", f"tcp/127.0.0.1:{free_port()}")
    assert rec.returncode != 0 and "Traceback" not in rec.stderr
    assert "junk.mcap already exists" in rec.stderr
    assert out.read_bytes() == b"not an mcap file at all"
