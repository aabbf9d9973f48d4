"""The emulator itself: the pty and its symlink, pluggable counts, actuator commands, the CLI."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import serial
from acq_helpers import make_board

from softtwin.acquisition import BoardProtocol, Frame
from softtwin.acquisition.emulator import BoardEmulator, Fault, smooth_counts


def test_symlink_points_at_a_pty_and_goes_away(tmp_path, proto):
    emu = BoardEmulator(proto, link=tmp_path / "dev" / "board").start()
    assert os.path.islink(emu.path) and os.readlink(emu.path) == emu.device
    assert emu.device.startswith("/dev/")
    emu.unplug(0.2)
    deadline = time.monotonic() + 1
    while os.path.lexists(emu.path):
        assert time.monotonic() < deadline
    while not os.path.lexists(emu.path):
        assert time.monotonic() < deadline + 1
    assert emu.unplugs == 1 and emu.plugged
    emu.stop()
    assert not os.path.lexists(emu.path)


def test_default_link_is_private_and_removed(proto):
    emu = BoardEmulator(proto).start()
    folder = os.path.dirname(emu.path)
    assert os.path.islink(emu.path)
    emu.stop()
    assert not os.path.exists(folder)


def test_smooth_counts_stay_in_range_and_vary_slowly(profile):
    source = smooth_counts(profile.sensors.range_counts, seed=0)
    t = np.linspace(0, 30, 3001)
    values = np.array([source(x) for x in t])
    lo, hi = np.array(profile.sensors.range_counts).T
    assert np.all(values >= lo) and np.all(values <= hi)
    steps = np.abs(np.diff(values, axis=0)) / (hi - lo)
    assert steps.max() < 0.01                               # < 1 % of the range per 10 ms
    assert np.all(values.max(axis=0) - values.min(axis=0) > 0.5 * (hi - lo))


def test_pluggable_counts_source(board, emulator):
    emulator.set_counts(lambda t: np.arange(16) * 1000.4)
    r = board.read_frame()
    assert isinstance(r, Frame)
    np.testing.assert_array_equal(r.counts, np.rint(np.arange(16) * 1000.4))
    emulator.set_counts(lambda t: np.full(16, 1e9))         # clipped to what 16 bits carry
    assert board.read_frame().counts.max() == 65535


def test_a_broken_counts_source_means_silence_not_a_dead_emulator(board, emulator):
    emulator.set_counts(lambda t: [1, 2, 3])
    assert board.read_frame().reason.value == "timeout"
    emulator.set_counts(lambda t: np.full(16, 5))
    assert isinstance(board.read_frame(), Frame)


def test_faults_have_the_expected_reasons():
    assert Fault.SILENCE.reason.value == "timeout"
    assert Fault.UNPLUG.reason.value == "device_gone"
    assert {f.reason.value for f in Fault} >= {"garbage", "partial_line", "field_count", "not_a_number",
                                               "out_of_range", "boot_message"}


def test_actuator_commands(tmp_path):
    proto = BoardProtocol(timeout_s=0.2)
    got = []
    with BoardEmulator(proto, link=tmp_path / "act", actuator=True, on_setpoint=lambda k, v: got.append((k, v))) as emu:
        with serial.serial_for_url(emu.path, baudrate=9600, timeout=0.5) as port:
            port.write(b"A45\r\n")
            assert port.readline() == b"A45\r\n"
            port.write(b"P70\n")
            assert port.readline() == b"P70\r\n"
            port.write(b"P100\n")                          # outside 55-90
            assert port.readline() == b"?P100\r\n"
            port.write(b"Axy\r")
            assert port.readline() == b"?Axy\r\n"
            emu.leak()
            assert port.readline() == b"L\r\n"
            port.write(b"a")                               # the sensor request still works on the same line
            lines = [port.readline() for _ in range(4)]
            assert isinstance(proto.parse(b"".join(lines)), Frame)
        assert (emu.angle_deg, emu.pressure_setpoint) == (45, 70)
        assert got == [("A", 45), ("P", 70)]


def test_actuator_mode_refuses_a_colliding_request_byte():
    with pytest.raises(ValueError):
        BoardEmulator(BoardProtocol(request=b"A"), actuator=True)


def test_cli_subprocess_serves_until_interrupted(tmp_path, proto):
    link = tmp_path / "cli-board"
    proc = subprocess.Popen([sys.executable, "-m", "softtwin", "emulate-board", "--link", str(link),
                             "--fault-rate", "0"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        first = proc.stdout.readline().strip()
        assert first == str(link)
        board = make_board(first, proto)
        results = [board.read_frame() for _ in range(20)]
        board.close()
        assert all(isinstance(r, Frame) for r in results)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "answered 20 request(s)" in err
    assert not os.path.lexists(link)


def test_cli_arguments():
    import argparse

    from softtwin.cli import emulate_board as emulator

    parser = argparse.ArgumentParser()
    emulator.add_arguments(parser)
    args = parser.parse_args(["--link", "/tmp/x", "--fault-rate", "0.1", "--profile", "bellows-finger"])
    assert (args.link, args.fault_rate, args.profile) == ("/tmp/x", 0.1, "bellows-finger")
    bad = parser.parse_args(["--faults", "nonsense"])
    assert emulator.run(bad) == 2


def test_link_never_replaces_a_real_file(tmp_path, proto):
    victim = tmp_path / "precious"
    victim.write_text("keep me")
    with pytest.raises(ValueError):
        BoardEmulator(proto, link=victim)
    assert victim.read_text() == "keep me"
