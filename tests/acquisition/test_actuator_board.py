"""The actuator board client: command format, acknowledgements, against the emulated board on a pty."""

from __future__ import annotations

import pytest

from softtwin.acquisition.actuator_board import ActuatorBoard, format_command, parse_ack
from softtwin.acquisition.board_protocol import BoardProtocol
from softtwin.acquisition.emulator import BoardEmulator


def test_commands_outside_the_board_range_are_never_sent():
    assert format_command("P", 70) == "P70" and format_command("A", 0) == "A0"
    with pytest.raises(ValueError, match="55-90"):
        format_command("P", 54)
    with pytest.raises(ValueError, match="0-120"):
        format_command("A", 121)
    with pytest.raises(ValueError, match="unknown"):
        format_command("X", 1)


def test_parse_ack():
    assert parse_ack("P70", ["P70"]).ok
    refused = parse_ack("P70", ["?P70"])
    assert not refused.ok and "refused" in refused.detail
    leak = parse_ack("A5", ["L", "A5"])
    assert leak.ok and leak.leak
    assert parse_ack("A5", []).detail == "no answer"
    assert "unexpected" in parse_ack("A5", ["1,2,3,4"]).detail


def test_set_points_reach_the_emulated_board(tmp_path):
    got = []
    with BoardEmulator(BoardProtocol(), link=tmp_path / "act", actuator=True,
                       on_setpoint=lambda k, v: got.append((k, v))) as emu:
        board = ActuatorBoard(emu.path, timeout_s=1.0)
        assert board.open()
        try:
            assert board.command("A", 45).ok and board.command("P", 90).ok
        finally:
            board.close()
        assert got == [("A", 45), ("P", 90)]
        assert (emu.angle_deg, emu.pressure_setpoint) == (45, 90)
        assert board.counters.acknowledged == 2 and board.counters.failed == 0


def test_a_board_that_does_not_answer_counts_failures(tmp_path):
    with BoardEmulator(BoardProtocol(), link=tmp_path / "mute") as emu:      # no actuator: commands unanswered
        board = ActuatorBoard(emu.path, timeout_s=0.1)
        assert board.open()
        try:
            ack = board.command("P", 60)
        finally:
            board.close()
    assert not ack.ok and ack.detail == "no answer"
    assert board.counters.consecutive_failures == 1


def test_a_missing_port_is_a_clear_error(tmp_path):
    board = ActuatorBoard(str(tmp_path / "nothing"))
    assert not board.open()
    assert "cannot open the actuator board" in board.open_error


def test_garbage_answers_are_failed_acks_not_errors():
    junk = bytes(range(256)).decode("ascii", "replace")      # what the reader makes of binary noise
    for lines in ([junk], ["P7"], ["p70"], ["P70 "], ["?"], ["L", "L"], ["x" * 10_000]):
        ack = parse_ack("P70", lines)
        assert not ack.ok and len(ack.detail) < 200 and "\n" not in ack.detail, lines   # one bounded line
    assert parse_ack("P70", [junk, "P70"]).ok                 # noise before the echo does not hide it
