"""The pressure station as the flex finger's live source (in this process, real Zenoh on loopback,
the emulated board in its own process on a pty): frames with the profile's channels and the true
curvature beside them; a board that sends garbage or stops answering is counted, and the source
goes on when it answers again."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from softtwin import keys, msgs
from softtwin.bus.ports import free_port
from softtwin.bus.session import BusConfig, open_session
from softtwin.profiles import load_profile
from softtwin.sources.station import StationSource, station_frame
from softtwin.station.firmware import Fault

pytestmark = pytest.mark.e2e
PROFILE = load_profile("flex-finger")
ROBOT = "flexsrc"


def wait(cond, timeout: float = 30.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.05)
    return False


def test_station_source_counts_faults_and_goes_on():
    ep = f"tcp/127.0.0.1:{free_port()}"
    a = open_session(BusConfig(listen=(ep,), multicast=False))
    b = open_session(BusConfig(connect=(ep,), listen=(), multicast=False))
    reg = msgs.SchemaRegistry.default()
    got: dict[str, list] = {"sensors/raw": [], "truth/radius": []}
    lock = threading.Lock()

    def on(stream):
        t = keys.stream(stream).type_name

        def cb(sample):
            with lock:
                got[stream].append(reg.decode(t, sample.payload.to_bytes()))
        return cb
    subs = [b.declare_subscriber(keys.data_key(ROBOT, s), on(s)) for s in got]
    source = StationSource(a, PROFILE, ROBOT, reg, port=None, rate_hz=10.0, camera=False)
    try:
        source.start()
        assert wait(lambda: len(got["sensors/raw"]) >= 5), source.summary()
        source.emulator.inject(Fault.GARBAGE, 2)
        source.emulator.inject(Fault.CORRUPT, 2)
        # garbage before an answer, corrupted answers: seen and counted by the client as line faults
        line_faults = ("garbage", "checksum", "syntax", "overlong")
        assert wait(lambda: sum(source.client.counters.errors.get(k, 0) for k in line_faults) >= 1), source.summary()
        source.emulator.stop_answering()
        errors0 = source.errors
        assert wait(lambda: source.errors >= errors0 + 5), source.summary()
        with lock:
            n_stalled = len(got["sensors/raw"])
        source.emulator.resume()
        assert wait(lambda: len(got["sensors/raw"]) >= n_stalled + 5), source.summary()
    finally:
        source.close()
        for s in subs:
            s.undeclare()
        b.close()
        a.close()
    summary = source.summary()
    assert summary["request_errors"] == source.errors >= 5 and summary["client"]["errors_total"] >= 5
    raw = got["sensors/raw"]
    assert list(raw[0]["channel_names"]) == PROFILE.sensors.channel_names and raw[0]["source"] == "station:emulated"
    index = [int(m["sample_index"]) for m in raw]
    assert index == sorted(index) and len(set(index)) == len(index)
    truth = {msgs.stamp_to_ns(m["header"]["stamp"]) for m in got["truth/radius"]}
    # the truth of a sample comes over the emulator's pipe; one late under load is left out, never misplaced
    assert truth <= {msgs.stamp_to_ns(m["header"]["stamp"]) for m in raw} and len(truth) >= len(raw) // 2
    assert all(np.isfinite(np.asarray(m["values"])).all() for m in raw)


def test_messages_and_a_missing_port():
    class Sample:
        counter, board_time_s, pressure_bar, strain_v, valve_duty, reference_bar = 7, 1.5, 0.8, 1.9, 0.35, 1.0

    frame = station_frame(PROFILE, 123, Sample, "station:emulated")
    assert list(frame["values"]) == [1.5, 0.8, 1.9, 0.35, 1.0] and frame["sample_index"] == 7
    with pytest.raises(OSError, match="cannot open /nonexistent/station"):
        StationSource(None, PROFILE, ROBOT, msgs.SchemaRegistry.default(), port="/nonexistent/station")
