"""The shared serial life cycle, through both of its users over real ptys (no mocks): a close from
another thread lets the exchange in flight finish before the port goes, with no error and no drop;
the station's emulator unplugs and replugs like the board's; the firmware modules carry no CLI."""

from __future__ import annotations

import ast
import logging
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from softtwin.acquisition import BoardProtocol, Frame, SensorBoard
from softtwin.acquisition.actuator_board import Ack, ActuatorBoard
from softtwin.acquisition.emulator import BoardEmulator, smooth_counts
from softtwin.profiles import load_profile
from softtwin.serialio import LinkCounters, ReconnectingPort
from softtwin.station import firmware as station_firmware
from softtwin.station.client import ClientError, StampedSample, StationClient
from softtwin.station.firmware import StationEmulator

WAIT_S = 10.0  # only a bound on waiting for an event that must come; never a timing assertion


class Gate:
    """Holds the firmware thread at one point until released, so a test knows an exchange is in flight."""

    def __init__(self) -> None:
        self.entered = threading.Event()
        self.release = threading.Event()

    def hold(self) -> None:
        self.entered.set()
        assert self.release.wait(WAIT_S), "the test never released the firmware"


def close_while_in_flight(client: ReconnectingPort, gate: Gate, exchange):
    """Start `exchange` on a thread, close the client from another one while the answer is held back."""
    result: list = []
    reader = threading.Thread(target=lambda: result.append(exchange()))
    reader.start()
    assert gate.entered.wait(WAIT_S), "the request never reached the emulator"
    closer = threading.Thread(target=client.close)
    closer.start()
    while not client.closed:
        time.sleep(0.005)
    gate.release.set()
    reader.join(WAIT_S)
    closer.join(WAIT_S)
    assert not reader.is_alive() and not closer.is_alive()
    return result[0]


def test_board_close_during_a_read_lets_the_frame_finish(tmp_path, caplog):
    profile = load_profile("bellows-finger")
    proto = replace(BoardProtocol.from_profile(profile), timeout_s=WAIT_S)
    gate = Gate()
    smooth = smooth_counts(profile.sensors.range_counts)

    def counts(t: float) -> np.ndarray:
        gate.hold()
        return smooth(t)

    with BoardEmulator(proto, ranges=profile.sensors.range_counts, counts=counts, link=tmp_path / "b") as emu:
        board = SensorBoard(emu.path, proto)
        with caplog.at_level(logging.WARNING):
            result = close_while_in_flight(board, gate, board.read_frame)
        assert isinstance(result, Frame), result
        np.testing.assert_array_equal(result.counts, emu.sent[-1].counts)
        assert not board.connected
        c = board.counters
        assert (c.frames, c.dropped, c.disconnects) == (1, 0, 0), c
        assert board.read_frame().detail == "board closed"
    assert not [r for r in caplog.records if r.levelno >= logging.ERROR]
    assert not [r for r in caplog.records if "device gone" in r.getMessage()]


def test_station_close_during_a_request_lets_the_answer_finish(tmp_path, caplog):
    gate = Gate()
    with StationEmulator(link=tmp_path / "s", on_sample=lambda counter, state: gate.hold()) as emu:
        client = StationClient(emu.path, timeout_s=WAIT_S)
        with caplog.at_level(logging.WARNING):
            result = close_while_in_flight(client, gate, client.request_sample)
        assert isinstance(result, StampedSample), result
        assert not client.connected
        snap = client.counters.snapshot()
        assert snap["samples"] == 1 and snap["errors_total"] == 0 and snap["disconnects"] == 0, snap
        assert client.request_sample().detail == "client closed"
    assert not [r for r in caplog.records if r.levelno >= logging.ERROR]


def test_station_emulator_unplugs_and_the_client_reconnects(tmp_path):
    with StationEmulator(link=tmp_path / "s") as emu:
        client = StationClient(emu.path, timeout_s=0.2, reconnect_min_s=0.01, reconnect_max_s=0.05)
        try:
            assert isinstance(client.request_sample(), StampedSample)
            emu.unplug(0.3)
            assert not emu.plugged and not Path(emu.path).exists()
            r = client.request_sample()
            assert isinstance(r, ClientError) and r.kind == "device_gone", r
            for _ in range(200):
                if isinstance(client.request_sample(), StampedSample):
                    break
                time.sleep(0.02)
            else:
                raise AssertionError(client.counters.snapshot())
        finally:
            client.close()
        c = client.counters
        assert (emu.unplugs, c.disconnects, c.reconnects, c.connects) == (1, 1, 1, 2)
        assert c.gap_s == c.last_gap_s > 0


def test_both_clients_count_the_link_alike():
    assert isinstance(SensorBoard("loop://").counters, LinkCounters)
    assert isinstance(StationClient("loop://").counters, LinkCounters)
    assert isinstance(ActuatorBoard("loop://").counters, LinkCounters)


def test_actuator_close_during_a_command_lets_the_ack_finish(tmp_path, caplog):
    gate = Gate()
    with BoardEmulator(BoardProtocol(), link=tmp_path / "a", actuator=True,
                       on_setpoint=lambda kind, value: gate.hold()) as emu:
        board = ActuatorBoard(emu.path, timeout_s=WAIT_S)
        assert board.open()
        with caplog.at_level(logging.WARNING):
            result = close_while_in_flight(board, gate, lambda: board.command("P", 70))
        assert isinstance(result, Ack) and result.ok, result
        assert not board.connected
        c = board.counters
        assert (c.sent, c.acknowledged, c.failed, c.disconnects) == (1, 1, 0, 0), c
        assert board.command("A", 10).detail == "the actuator board is closed"
    assert not [r for r in caplog.records if r.levelno >= logging.ERROR]


def test_actuator_emulator_unplugs_and_the_board_reconnects(tmp_path):
    with BoardEmulator(BoardProtocol(), link=tmp_path / "a", actuator=True) as emu:
        board = ActuatorBoard(emu.path, timeout_s=0.2, reconnect_min_s=0.01, reconnect_max_s=0.05)
        try:
            assert board.command("A", 30).ok
            emu.unplug(0.3)
            assert not board.command("A", 31).ok
            for _ in range(200):
                if board.command("A", 32).ok:
                    break
                time.sleep(0.02)
            else:
                raise AssertionError(board.counters)
        finally:
            board.close()
        c = board.counters
        assert (c.disconnects, c.reconnects, c.connects) == (1, 1, 2), c
        assert emu.angle_deg == 32


def test_the_station_firmware_has_no_cli():
    """Argparse lives in softtwin.cli (`softtwin emulate-station`), and a firmware module never imports upwards."""
    tree = ast.parse(Path(station_firmware.__file__).read_text())
    names = {alias.name for node in ast.walk(tree) if isinstance(node, ast.Import) for alias in node.names}
    names |= {node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom) and node.module}
    assert "argparse" not in names
    assert not [n for n in names if n.startswith("softtwin.cli")]
