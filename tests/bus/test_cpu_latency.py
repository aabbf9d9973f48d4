"""The PM QoS request: what it writes, how long it holds, and clear errors where it cannot."""

import os
import struct
import subprocess

import pytest

from softtwin.bus.cpu_latency import DEVICE, CpuLatencyError, CpuLatencyRequest
from st_helpers import softtwin_cmd


def test_writes_the_limit_as_a_native_int32_and_holds_until_closed(tmp_path):
    dev = tmp_path / "cpu_dma_latency"
    dev.write_bytes(b"")
    with CpuLatencyRequest(25, dev) as req:
        assert req.held and req.limit_us == 25
        assert struct.unpack("=i", dev.read_bytes()) == (25,)
    assert not req.held
    req.close()  # closing twice is harmless


@pytest.mark.parametrize("limit", [-1, 2_000_000_001])
def test_a_limit_out_of_range_is_refused(tmp_path, limit):
    with pytest.raises(CpuLatencyError, match="0..2000000000"):
        CpuLatencyRequest(limit, tmp_path / "dev")


def test_no_device_and_a_device_that_cannot_be_written_give_one_line(tmp_path):
    with pytest.raises(CpuLatencyError, match="no .* on this machine"):
        CpuLatencyRequest(0, tmp_path / "missing")
    with pytest.raises(CpuLatencyError, match="cannot open"):
        CpuLatencyRequest(0, tmp_path)  # a directory


def test_the_real_device_when_this_process_may_write_it():
    if not os.access(DEVICE, os.W_OK):
        pytest.skip(f"no write access to {DEVICE} here")
    with CpuLatencyRequest(0) as req:
        assert req.held


def test_stage_refuses_a_bad_flag_with_one_line():
    proc = subprocess.run(softtwin_cmd("stage", "ffnn", "--cpu-dma-latency", "-3", "--no-multicast"),
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "--cpu-dma-latency must be 0..2000000000 us, got -3" in proc.stderr
    assert "Traceback" not in proc.stderr
