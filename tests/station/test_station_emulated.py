"""The emulated station in its own process: truth paired by counter, control over the pipe, clean errors."""

import pytest

from softtwin.station.client import ClientError, StampedSample, StationClient
from softtwin.station.emulated import EmulatorProcess
from softtwin.station.firmware import Fault, FirmwareConfig
from softtwin.station.plant import PlantConfig


def test_truth_pairs_with_every_answer_and_control_works(tmp_path):
    with EmulatorProcess(FirmwareConfig(plant=PlantConfig(seed=3)), link=tmp_path / "st") as emu, \
            StationClient(emu.path, timeout_s=0.2) as client:
        assert emu.path == str(tmp_path / "st")
        client.set_reference(1.2)
        good = [r for r in (client.request_sample() for _ in range(10)) if isinstance(r, StampedSample)]
        assert good
        for r in good:
            truth = emu.truth_for(r.sample.counter, 1.0)
            assert truth is not None and truth.t_s == pytest.approx(r.sample.board_time_s, abs=1e-6)
            assert emu.truth_ready(r.sample.counter) is truth
        assert emu.truth_ready(10_000) is None
        emu.inject(Fault.CORRUPT)
        assert emu.stats()["requests"] >= 11     # the stats round trip also orders the inject before the next request
        bad = client.request_sample()   # (a timeout only when the machine is too loaded to deliver it in time)
        assert isinstance(bad, ClientError) and bad.kind in ("checksum", "timeout")
        emu.stop_answering()
        emu.stats()
        assert client.request_sample().kind == "timeout"
        emu.resume()
        emu.stats()
        assert any(isinstance(client.request_sample(), StampedSample) for _ in range(5))
        s = emu.stats()
        assert s["faults"] == {"corrupt": 1} and s["ignored_lines"] == 1
        assert set(s["outlier_glitches"]) == {"pressure", "strain"}
    assert not (tmp_path / "st").exists()            # the pty link is gone with the process
    assert emu.stats() == {}                           # no process, no counters; the truths received are kept
    assert emu.truth_ready(good[0].sample.counter) is not None


def test_a_start_failure_is_reported(tmp_path):
    blocker = tmp_path / "not-a-link"
    blocker.write_text("a file")
    with pytest.raises(OSError, match="exists and is not a symlink"):
        EmulatorProcess(link=blocker).start()
    with pytest.raises(ValueError):
        EmulatorProcess(fault_rate=2.0)
