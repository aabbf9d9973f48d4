"""Fault: hosts whose clocks differ (libfaketime shifts a process's CLOCK_REALTIME, Zenoh's too).

The virtual actuator (`stage source`) runs with its clock 2.5 s behind the recorder's,
the network (`stage ffnn`) with its clock 1.5 s ahead; the recorder keeps the real time.
Stamps stay consistent because they come from the source: every marker carries the
header stamp of the sensor frame it came from (whatever ffnn's clock says), and each
sample's publish_time is the HLC of the session that sent it (the source's frames: the
source's clock, not the recorder's). The recorder measures each source's offset
(log_time - HLC stamp, median) and writes it into `softtwin.stats`: -2.5 s and +1.5 s
show up as +2.5 s and -1.5 s (plus the transport latency).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from softtwin.bus.ports import free_port
from st_helpers import softtwin_cmd

pytestmark = pytest.mark.e2e
FAKETIME = shutil.which("faketime")  # Debian package faketime (libfaketime)
SOURCE_OFFSET_S = -2.5
FFNN_OFFSET_S = 1.5
TOLERANCE_S = 0.5  # the transport latency of a loaded 2-core machine stays well below it
SENSORS, MARKERS = "softtwin/f1/sensors/raw", "softtwin/f1/markers"


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    from softtwin.pipeline.model_setup import ensure_model
    from softtwin.profiles import load_profile

    path, _ = ensure_model(load_profile("bellows-finger"), tmp_path_factory.mktemp("clock-model") / "m.onnx",
                           n=300, say=lambda m: None)
    return path


def _shifted(offset_s: float, argv: list[str]) -> list[str]:
    """`argv` with its wall clock shifted by `offset_s`. The monotonic clock is left alone (shifted, the
    stages' timed waits hang) and FORCE_MONOTONIC_FIX keeps Python's sleep from failing with EINVAL; the
    `faketime` wrapper (not a bare LD_PRELOAD, with which sleep still fails) forks the program and waits."""
    return ["env", "FAKETIME_DONT_FAKE_MONOTONIC=1", "FAKETIME_FORCE_MONOTONIC_FIX=1",
            FAKETIME, "-f", f"{offset_s:+g}", *argv]


def _start(argv: list[str]) -> subprocess.Popen:
    """In its own process group, so `_kill` reaches the program under the faketime wrapper too."""
    return subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ),
                            start_new_session=True)


def _kill(proc: subprocess.Popen) -> None:
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.communicate(timeout=60)


def _wait_ready(proc: subprocess.Popen, timeout_s: float = 120) -> None:
    deadline = time.monotonic() + timeout_s
    seen = []
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line:
            break
        seen.append(line)
        if "Ctrl-C to stop" in line:
            return
    raise AssertionError(f"not ready: {seen} (exit {proc.poll()})")


def _stamp_ns(decoded) -> int:
    return int(decoded.header.stamp.sec) * 1_000_000_000 + int(decoded.header.stamp.nanosec)


@pytest.mark.skipif(FAKETIME is None, reason="faketime is not installed (Debian package faketime)")
def test_clock_offsets_between_hosts_are_measured_and_stamps_stay_the_sources(tmp_path, model):
    shifted_now = float(subprocess.run(_shifted(-100, [sys.executable, "-c", "import time; print(time.time())"]),
                                       capture_output=True, text=True).stdout)
    assert shifted_now - time.time() == pytest.approx(-100, abs=5), "libfaketime does not shift the clock here"
    src_port, ffnn_port = free_port(), free_port()
    out = tmp_path / "clocks.mcap"
    procs = []
    try:
        rec = _start(softtwin_cmd("record", "softtwin/f1/**", "-o", str(out), "--no-multicast",
                                  "--listen", f"tcp/127.0.0.1:{free_port()}",
                                  "--connect", f"tcp/127.0.0.1:{src_port}", "--connect", f"tcp/127.0.0.1:{ffnn_port}"))
        procs.append(rec)
        ffnn = _start(_shifted(FFNN_OFFSET_S, softtwin_cmd(
            "stage", "ffnn", "--model", str(model), "--no-multicast", "--listen", f"tcp/127.0.0.1:{ffnn_port}",
            "--connect", f"tcp/127.0.0.1:{src_port}")))
        procs.append(ffnn)
        _wait_ready(rec)
        _wait_ready(ffnn)
        source = _start(_shifted(SOURCE_OFFSET_S, softtwin_cmd(
            "stage", "source", "--rate", "50", "--duration", "6", "--no-multicast",
            "--listen", f"tcp/127.0.0.1:{src_port}")))
        procs.append(source)
        # under load libfaketime's clock_nanosleep sometimes fails Python's sleep (EINVAL) and the source ends
        # early with a traceback: an artefact of the injection, so only what reached the recording is checked
        source.communicate(timeout=180)
        time.sleep(1.0)
        _kill(ffnn)  # under libfaketime a stage's clean exit can hang in a timed wait; its output is recorded
        rec.send_signal(signal.SIGINT)
        rec_out, rec_err = rec.communicate(timeout=60)
        assert rec.returncode == 0 and "Traceback" not in rec_err, rec_err
    finally:
        for p in procs:
            if p.poll() is None:
                _kill(p)

    frames: dict[str, list[tuple[int, int, int]]] = {SENSORS: [], MARKERS: []}
    stats = {}
    with open(out, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, message, decoded in reader.iter_decoded_messages(topics=[SENSORS, MARKERS]):
            frames[channel.topic].append((_stamp_ns(decoded), message.publish_time, message.log_time))
        for md in reader.iter_metadata():
            if md.name == "softtwin.stats":
                stats = dict(md.metadata)
    sensors, markers = np.array(frames[SENSORS]), np.array(frames[MARKERS])
    assert len(sensors) > 50 and len(markers) > 50
    # derived stamps are the source's, whatever the clock of the host that computed them
    # (the recorder may have joined the source a little after ffnn did: compare where both were recorded)
    both = markers[(markers[:, 0] >= sensors[:, 0].min()) & (markers[:, 0] <= sensors[:, 0].max())]
    assert len(both) > 50 and set(both[:, 0]) <= set(sensors[:, 0])
    # the source's HLC stamp and its header stamp come from the same (shifted) clock ...
    assert np.all(np.abs(sensors[:, 1] - sensors[:, 0]) < TOLERANCE_S * 1e9)
    # ... which is 2.5 s behind the recorder's
    assert np.median(sensors[:, 2] - sensors[:, 0]) / 1e9 == pytest.approx(-SOURCE_OFFSET_S, abs=TOLERANCE_S)
    # the markers' HLC stamps are ffnn's clock: 1.5 s ahead
    assert np.median(markers[:, 2] - markers[:, 1]) / 1e9 == pytest.approx(-FFNN_OFFSET_S, abs=TOLERANCE_S)

    # the measured offsets are in the session's stats, one per source, with the keys each sent
    offsets = json.loads(stats["clock_offsets"])
    by_key = {k: o for o in offsets.values() for k in o["keys"]}
    assert by_key[SENSORS]["median_ns"] / 1e9 == pytest.approx(-SOURCE_OFFSET_S, abs=TOLERANCE_S), offsets
    assert by_key[MARKERS]["median_ns"] / 1e9 == pytest.approx(-FFNN_OFFSET_S, abs=TOLERANCE_S), offsets
    assert len(offsets) >= 2 and all(o["samples"] > 0 for o in offsets.values())
    for source_id, o in offsets.items():
        assert int(stats[f"clock_offset_ns.{source_id}"]) == o["median_ns"]
