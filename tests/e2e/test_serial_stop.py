"""A normal stop of `softtwin run --source serial:PORT` (duration, SIGTERM) against a firmware emulator
on a real pty: the frame in flight is read and published, then the port is closed, with no error
line and no dropped frame. Before the shared serial client, the port was closed under the reader's
pyserial call, and every stop of the 2018 board ended in a `TypeError` traceback and a
`device_gone` drop. The pressure station (flex finger) goes through the same client.

The board's emulator paces its answers at 9600 baud (~88 ms a frame), so the reader is inside a
read almost all the time and a stop always lands in the middle of one.
"""

from __future__ import annotations

import json
import signal
import subprocess
import time

import pytest

from softtwin.acquisition.emulator import BoardEmulator
from softtwin.profiles import load_profile
from softtwin.station.firmware import StationEmulator
from st_helpers import bus_flags, softtwin_cmd

pytestmark = pytest.mark.e2e
PROFILE = load_profile("bellows-finger")


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    from softtwin.pipeline.model_setup import ensure_model

    path, _card = ensure_model(PROFILE, tmp_path_factory.mktemp("model") / "m.onnx", n=300, say=lambda m: None)
    return path


@pytest.fixture
def emulator(tmp_path):
    emu = BoardEmulator.from_profile(PROFILE, link=tmp_path / "board", baud_timing=True).start()
    yield emu
    emu.stop()


def run_cmd(emulator, model, *extra: str) -> list[str]:
    return softtwin_cmd("run", "--source", f"serial:{emulator.path}", "--model", str(model), *extra, *bus_flags())


def wait_for(cond, timeout_s: float = 60.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.05)
    return False


def check_clean_stop(proc: subprocess.Popen, out: str, err: str, emulator: BoardEmulator) -> None:
    assert proc.returncode == 0, err
    for bad in ("ERROR", "Traceback", "dropped a frame", "device gone"):
        assert bad not in err, err
    source = json.loads(out.strip().splitlines()[-1])["source"]
    assert source["dropped"] == 0, (source, err)
    assert source["out"] == source["in"] > 0, source
    # every request the board answered was read to its end and published: none cut off by the stop
    assert emulator.requests == source["in"], (emulator.requests, source)


def test_duration_stop_closes_the_port_after_the_last_frame(tmp_path, emulator, model):
    proc = subprocess.Popen(run_cmd(emulator, model, "--duration", "4"), cwd=tmp_path, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    check_clean_stop(proc, out, err, emulator)


def test_sigterm_closes_the_port_after_the_last_frame(tmp_path, emulator, model):
    proc = subprocess.Popen(run_cmd(emulator, model), cwd=tmp_path, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        assert wait_for(lambda: emulator.requests >= 10 or proc.poll() is not None), "no requests reached the board"
        assert proc.poll() is None, proc.communicate()[1]
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    check_clean_stop(proc, out, err, emulator)


@pytest.mark.parametrize("stop", ["duration", "sigterm"])
def test_station_stop_is_clean(tmp_path, stop):
    with StationEmulator(link=tmp_path / "station") as emu:
        cmd = softtwin_cmd("run", "--profile", "flex-finger", "--source", f"serial:{emu.path}", *bus_flags(),
                           *(["--duration", "4"] if stop == "duration" else []))
        proc = subprocess.Popen(cmd, cwd=tmp_path, text=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        try:
            if stop == "sigterm":
                assert wait_for(lambda: emu.requests >= 10 or proc.poll() is not None), "no request reached it"
                assert proc.poll() is None, proc.communicate()[1]
                proc.send_signal(signal.SIGTERM)
            out, err = proc.communicate(timeout=120)
        finally:
            if proc.poll() is None:
                proc.kill()
        answered = emu.requests
    assert proc.returncode == 0, err
    for bad in ("ERROR", "Traceback", "device gone"):
        assert bad not in err, err
    source = json.loads(out.strip().splitlines()[-1])["source"]
    client = source["client"]
    assert source["dropped"] == 0 and source["request_errors"] == 0 and client["errors_total"] == 0, source
    assert source["out"] == source["in"] == client["samples"] > 0, source
    assert client["commands"] == answered, (client, answered)   # no request left unanswered by the stop
