"""Serial devices that come and go: one reconnecting pyserial client and one pty emulator.

Both serial devices of softtwin, the 2018 sensor board (:mod:`softtwin.acquisition`) and the
pressure station (:mod:`softtwin.station`), are request/answer protocols over a port that may
vanish (a USB cable pulled, an emulator's pty closed) and come back. The life cycle around the
protocol is the same for both, so it lives here once, below the stages and free of softtwin imports:

- :class:`~softtwin.serialio.client.ReconnectingPort`: opens a serial URL lazily, reopens it with
  backoff after the device went away, counts the outages (:class:`~softtwin.serialio.client.LinkCounters`),
  and closes the port only once the exchange in flight has finished.
- :class:`~softtwin.serialio.emulator.PtyEmulator`: a firmware thread serving the master side of
  a pty behind a stable symlink (:class:`~softtwin.serialio.emulator.PtyLink`), with queued or
  random faults, unplugging and replugging, and calls run on the firmware thread.
"""

from softtwin.serialio.client import DEVICE_ERRORS, LinkCounters, ReconnectingPort
from softtwin.serialio.emulator import PtyEmulator, PtyLink

__all__ = ["DEVICE_ERRORS", "LinkCounters", "PtyEmulator", "PtyLink", "ReconnectingPort"]
