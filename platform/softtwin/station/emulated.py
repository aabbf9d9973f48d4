"""The emulated station in its own process: a board with its own CPU, like the real one.

In the session's process the emulator's 1 kHz loop would share the GIL with the camera rendering
and the radius fit, and the sample requests would wait for it (measured: host-stamp jitter p50
4.5 ms with the emulator as a thread, against the 2 ms p99 target). So :class:`EmulatorProcess`
runs :class:`~softtwin.station.firmware.StationEmulator` in a ``spawn`` child (no fork of a
process with Zenoh threads), serving the pty as before, and sends the true plant state of every
answered sample over a pipe *before* writing the answer, so when the host has the answer,
:meth:`EmulatorProcess.truth_for` finds the state the board sampled. A reader thread empties the
pipe all the time: a full pipe would block the board's thread and look like a hung firmware. Commands (hang, resume,
inject a fault, statistics, stop) go over the same pipe. With ``realtime_priority`` the child
runs with SCHED_FIFO (the thread sleeps in ``select`` between batches of ticks, 2-3 % of a core),
as a board would answer on its own CPU whatever the host's load.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import threading
from collections import OrderedDict
from pathlib import Path

from softtwin.errors import ConfigError
from softtwin.station.firmware import Fault, FirmwareConfig, StationEmulator, StationFirmware
from softtwin.station.plant import PlantState

_READY_TIMEOUT_S = 30.0


def _child_main(conn, config: FirmwareConfig, link: str | None, fault_rate: float, seed: int,
                realtime_priority: int | None = None) -> None:
    send_lock = threading.Lock()
    if realtime_priority is not None:  # a board has its own CPU: do not queue behind the host's tasks
        try:  # every thread (one waiting for the GIL behind a preempted one would wait anyway)
            for tid in os.listdir("/proc/self/task"):
                os.sched_setscheduler(int(tid), os.SCHED_FIFO, os.sched_param(realtime_priority))
        except (OSError, AttributeError):
            pass  # normal scheduling; the parent reports its own permission

    def on_sample(counter: int, state: PlantState) -> None:
        with send_lock:
            conn.send(("truth", counter, state))

    try:
        emu = StationEmulator(StationFirmware(config), link=link, fault_rate=fault_rate, seed=seed,
                              on_sample=on_sample, truth_history=16).start()
    except (OSError, ValueError) as exc:
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    with send_lock:
        conn.send(("ready", emu.path, emu.device))
    try:
        while True:
            try:
                cmd, *args = conn.recv()
            except (EOFError, OSError):
                break  # the parent went away
            if cmd == "stop":
                break
            if cmd == "hang":
                emu.stop_answering()
            elif cmd == "resume":
                emu.resume()
            elif cmd == "inject":
                emu.inject(Fault(args[0]), int(args[1]))
            elif cmd == "stats":
                stats = {"requests": emu.requests, "ignored_lines": emu.ignored_lines,
                         "faults": {f.value: n for f, n in emu.fault_counts.items()},
                         "outlier_glitches": emu.firmware.plant.glitches, "behind_ticks": emu.behind_ticks}
                with send_lock:
                    conn.send(("stats", stats))
    finally:
        emu.stop()
        conn.close()


class EmulatorProcess:
    """A :class:`StationEmulator` in a child process; same control surface, truth over a pipe."""

    def __init__(self, config: FirmwareConfig | None = None, *, link: str | os.PathLike | None = None,
                 fault_rate: float = 0.0, seed: int = 0, realtime_priority: int | None = None) -> None:
        if not 0.0 <= fault_rate <= 1.0:
            raise ConfigError("fault_rate must be in [0, 1]")
        self.config = config or FirmwareConfig()
        self.link = None if link is None else str(Path(link))
        self.fault_rate, self.seed, self.realtime_priority = fault_rate, seed, realtime_priority
        self.path: str | None = None
        self.device: str | None = None
        self._conn = None
        self._proc = None
        self._truth: OrderedDict[int, PlantState] = OrderedDict()
        self._stats: dict | None = None
        self._cond = threading.Condition()
        self._reader: threading.Thread | None = None
        self._reader_done = False

    def start(self) -> EmulatorProcess:
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe()
        self._proc = ctx.Process(target=_child_main, name="station-emulator",
                                 args=(child, self.config, self.link, self.fault_rate, self.seed,
                                       self.realtime_priority), daemon=True)
        self._proc.start()
        child.close()
        self._conn = parent
        if not parent.poll(_READY_TIMEOUT_S):
            self.stop()
            raise OSError("the emulated station did not start")
        try:
            msg = parent.recv()
        except (EOFError, OSError):
            msg = ("error", "it exited at start-up "
                            "(a script starting it needs an `if __name__ == \"__main__\":` guard)")
        if msg[0] != "ready":
            self.stop()
            raise OSError(f"the emulated station did not start: {msg[1]}")
        self.path, self.device = msg[1], msg[2]
        self._reader = threading.Thread(target=self._read, name="station-emulator-pipe", daemon=True)
        self._reader.start()
        return self

    def __enter__(self) -> EmulatorProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _read(self) -> None:
        """The reader thread: everything the child sends, so the pipe never fills and blocks the board."""
        conn = self._conn
        while True:
            try:
                kind, *rest = conn.recv()
            except (EOFError, OSError, ValueError):
                break
            with self._cond:
                if kind == "truth":
                    self._truth[rest[0]] = rest[1]
                    while len(self._truth) > 1000:
                        self._truth.popitem(last=False)
                elif kind == "stats":
                    self._stats = rest[0]
                self._cond.notify_all()
        with self._cond:
            self._reader_done = True
            self._cond.notify_all()

    def truth_ready(self, counter: int) -> PlantState | None:
        """The true state of sample ``counter`` if it arrived (never waits)."""
        with self._cond:
            return self._truth.get(counter)

    def truth_for(self, counter: int, timeout_s: float = 0.05) -> PlantState | None:
        """The true state when sample ``counter`` was taken (sent before its answer, so normally at once)."""
        with self._cond:
            self._cond.wait_for(lambda: counter in self._truth or self._reader_done, timeout_s)
            return self._truth.get(counter)

    def _send(self, *msg) -> None:
        if self._conn is not None:
            try:
                self._conn.send(msg)
            except (OSError, ValueError):
                pass

    def stop_answering(self) -> None:
        self._send("hang")

    def resume(self) -> None:
        self._send("resume")

    def inject(self, fault: Fault, times: int = 1) -> None:
        self._send("inject", fault.value, times)

    def stats(self, timeout_s: float = 3.0) -> dict:
        """The emulator's counters (requests, ignored lines, faults, outlier glitches); {} if it is gone."""
        with self._cond:
            self._stats = None
        self._send("stats")
        with self._cond:
            self._cond.wait_for(lambda: self._stats is not None or self._reader_done, timeout_s)
            return dict(self._stats or {})

    def stop(self) -> None:
        self._send("stop")
        if self._proc is not None:
            self._proc.join(timeout=5)
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join(timeout=2)
            self._proc = None
        if self._reader is not None:
            self._reader.join(timeout=2)
            self._reader = None
        if self._conn is not None:
            self._conn.close()
            self._conn = None
