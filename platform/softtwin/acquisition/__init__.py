"""Serial acquisition from the 2018 sensor board: pure parsing, a thin pyserial shell, an emulator.

- :mod:`softtwin.acquisition.board_protocol`: the wire format and its parser, no I/O.
  :class:`BoardProtocol` (from a profile's SerialSpec and SensorSpec), :func:`parse_response`
  -> :class:`Frame` (float64 counts, sensor-major) or :class:`FrameError` with a :class:`Reason`.
  The module docstring has the frame-rate budget: at 9600 baud a bellows-finger frame is ~85
  bytes, ~88 ms, at most ~11 frames/s; 100 Hz needs 115200 baud.
- :mod:`softtwin.acquisition.board`: :class:`SensorBoard`, whose ``read_frame()`` writes the
  request byte and returns a Frame or a FrameError, never raising for line or device trouble;
  per-reason :class:`BoardCounters` for the diagnostics key; rate-limited logging; reconnects
  with backoff when the device goes away and comes back.
- :mod:`softtwin.acquisition.emulator`: :class:`~softtwin.acquisition.emulator.BoardEmulator`, the
  firmware on a pseudo-terminal with injectable faults and an unplug (the ``softtwin
  emulate-board`` command is its CLI adapter, :mod:`softtwin.cli.emulate_board`).

The Zenoh node that publishes SensorFrame messages lives elsewhere and only needs
``SensorBoard.read_frame()`` and ``SensorBoard.counters``.
"""

from softtwin.acquisition.board import BoardCounters, SensorBoard
from softtwin.acquisition.board_protocol import BoardProtocol, Frame, FrameError, Reason, parse_line, parse_response

__all__ = ["BoardCounters", "BoardProtocol", "Frame", "FrameError", "Reason", "SensorBoard", "parse_line",
           "parse_response"]
