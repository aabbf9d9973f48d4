"""Fixtures: the bellows-finger profile, a board emulator on a real pty, a SensorBoard reading it."""

from __future__ import annotations

from dataclasses import replace

import pytest

from softtwin.acquisition import BoardProtocol, SensorBoard
from softtwin.acquisition.emulator import BoardEmulator
from softtwin.profiles import load_profile

TEST_TIMEOUT_S = 0.2  # the profile's 1 s would make every timeout case slow


@pytest.fixture
def profile():
    return load_profile("bellows-finger")


@pytest.fixture
def proto(profile):
    return replace(BoardProtocol.from_profile(profile), timeout_s=TEST_TIMEOUT_S)


@pytest.fixture
def emulator(tmp_path, profile, proto):
    emu = BoardEmulator(proto, ranges=profile.sensors.range_counts, link=tmp_path / "board", seed=1).start()
    yield emu
    emu.stop()


def make_board(path, proto, **kwargs) -> SensorBoard:
    kwargs.setdefault("reconnect_min_s", 0.02)
    kwargs.setdefault("reconnect_max_s", 0.1)
    kwargs.setdefault("quiet_s", 0.01)
    return SensorBoard(str(path), proto, **kwargs)


@pytest.fixture
def board(emulator, proto):
    b = make_board(emulator.path, proto)
    yield b
    b.close()
