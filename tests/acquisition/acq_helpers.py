"""Helpers shared by the acquisition tests (a unique module name, importable from any test folder)."""

from __future__ import annotations

from softtwin.acquisition import BoardProtocol, SensorBoard

TEST_TIMEOUT_S = 0.2  # the profile's 1 s would make every timeout case slow


def make_board(path, proto: BoardProtocol, **kwargs) -> SensorBoard:
    """A SensorBoard with quick reconnects and a short quiet wait, for tests."""
    kwargs.setdefault("reconnect_min_s", 0.02)
    kwargs.setdefault("reconnect_max_s", 0.1)
    kwargs.setdefault("quiet_s", 0.01)
    return SensorBoard(str(path), proto, **kwargs)
