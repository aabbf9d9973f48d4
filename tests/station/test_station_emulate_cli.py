"""`softtwin emulate-station`: the pressure station's firmware on a pty until SIGTERM or Ctrl-C, as a subprocess."""

from __future__ import annotations

import os
import signal
import subprocess

import pytest

from softtwin.station.client import StampedSample, StationClient
from st_helpers import softtwin_cmd


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_serves_until_a_signal_and_removes_its_link(tmp_path, sig):
    link = tmp_path / "station"
    proc = subprocess.Popen(softtwin_cmd("emulate-station", "--link", str(link)), text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        assert proc.stdout.readline().strip() == str(link)
        with StationClient(str(link), timeout_s=0.5) as client:
            results = [client.request_sample() for _ in range(10)]
        assert all(isinstance(r, StampedSample) for r in results), results
        proc.send_signal(sig)
        _out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "answered 10 line(s)" in err, err
    assert not os.path.lexists(link)


def test_bad_arguments_fail_clearly(tmp_path):
    p = subprocess.run(softtwin_cmd("emulate-station", "--fault-rate", "2"), capture_output=True, text=True,
                       timeout=60)
    assert p.returncode == 2 and "fault_rate must be in [0, 1]" in p.stderr, p.stderr
