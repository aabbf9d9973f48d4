"""Fixtures: the bellows-finger profile, a board emulator on a real pty, a SensorBoard reading it."""

from __future__ import annotations

from dataclasses import replace

import pytest
from acq_helpers import TEST_TIMEOUT_S, make_board

from softtwin.acquisition import BoardProtocol
from softtwin.acquisition.emulator import BoardEmulator
from softtwin.profiles import load_profile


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


@pytest.fixture
def board(emulator, proto):
    b = make_board(emulator.path, proto)
    yield b
    b.close()
