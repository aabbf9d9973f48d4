"""A device's firmware on a pseudo-terminal: `PtyLink` (the port) and `PtyEmulator` (the thread serving it).

Tests, docs and demos need the serial devices without hardware, and a reader must not be able to
tell: it opens :attr:`PtyEmulator.path`, a symlink to the current pty slave, exactly as it would
open ``/dev/ttyUSB0``. A subclass is the firmware: it handles the bytes the host wrote
(:meth:`PtyEmulator._on_bytes`) and answers with :meth:`PtyEmulator._write`; this base owns the
rest, once for the 2018 sensor board and the pressure station:

- the life cycle: :meth:`~PtyEmulator.start` plugs the pty and starts the firmware thread,
  :meth:`~PtyEmulator.stop` ends it and removes the symlink (also as a context manager);
- faults: :meth:`~PtyEmulator.inject` queues them, ``fault_rate`` draws them per answer from the
  seeded generator :attr:`PtyEmulator._rng`, and :meth:`~PtyEmulator._next_fault` hands them out;
- an unplug: :meth:`~PtyEmulator.unplug` closes the pty and removes the symlink, and a new pty
  appears at the same path after the given time, so the reader has to reconnect;
- :meth:`~PtyEmulator._call` runs a function on the firmware thread (between two requests) and
  waits for it, so control from a test never races the firmware's own writes.
"""

from __future__ import annotations

import enum
import logging
import os
import select
import shutil
import tempfile
import threading
import time
import tty
from collections import Counter, deque
from pathlib import Path
from typing import Callable, Generic, Self, Sequence, TypeVar

import numpy as np

from softtwin.errors import ConfigError

log = logging.getLogger(__name__)

F = TypeVar("F", bound=enum.Enum)


class PtyLink:
    """A pseudo-terminal reached through a stable symlink: the serial port of an emulated device.

    The emulator keeps the master side; the slave stays open on our side too, so the master never
    sees EIO while no reader is attached. :meth:`unplug` closes both sides and removes the symlink
    (a device pulled out); :meth:`plug` again makes a new pty at the same path. The symlink is
    replaced atomically, and a path that exists and is not a symlink is never replaced.
    """

    def __init__(self, link: str | os.PathLike | None = None, prefix: str = "softtwin-pty-",
                 name: str = "board") -> None:
        self._tmpdir: str | None = None
        if link is None:
            self._tmpdir = tempfile.mkdtemp(prefix=prefix)
            link = Path(self._tmpdir) / name
        self.link = Path(link)
        self.master: int | None = None
        self.slave: int | None = None
        self.device: str | None = None
        if os.path.lexists(self.link) and not os.path.islink(self.link):
            raise ConfigError(f"{self.link} exists and is not a symlink; refusing to replace it")

    @property
    def path(self) -> str:
        return str(self.link)

    @property
    def plugged(self) -> bool:
        return self.master is not None

    def plug(self) -> int:
        """A new pty behind the symlink; returns the master fd (raw mode: no echo, no CR/LF mapping)."""
        master, slave = os.openpty()
        tty.setraw(slave)
        self.master, self.slave = master, slave
        self.device = os.ttyname(slave)
        self.link.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.link.with_name(f".{self.link.name}.{os.getpid()}.tmp")
        if os.path.lexists(tmp):
            os.unlink(tmp)
        os.symlink(self.device, tmp)
        os.replace(tmp, self.link)
        return master

    def unplug(self) -> None:
        for fd in (self.master, self.slave):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self.master = self.slave = None
        try:
            if os.path.islink(self.link):
                os.unlink(self.link)
        except OSError:
            pass

    def close(self) -> None:
        """Unplug and remove the private folder of the symlink, if this link made one."""
        self.unplug()
        if self._tmpdir:
            shutil.rmtree(self._tmpdir, ignore_errors=True)
            self._tmpdir = None


class PtyEmulator(Generic[F]):
    """The firmware thread of an emulated serial device; see the module docstring.

    ``link``: the symlink to create (default: ``name`` in a private temporary folder named
    ``prefix...``); ``fault_rate``: the probability that :meth:`_next_fault` draws one of
    ``faults``; ``seed`` seeds :attr:`_rng`; ``poll_s``: the longest sleep of the thread between
    two calls of :meth:`_advance`; ``unplug_s``: the default length of an unplug.
    """

    thread_name = "pty-emulator"

    def __init__(self, *, link: str | os.PathLike | None, prefix: str, name: str, fault_rate: float = 0.0,
                 faults: Sequence[F] = (), seed: int = 0, poll_s: float = 0.5, unplug_s: float = 1.0) -> None:
        if not 0.0 <= fault_rate <= 1.0:
            raise ConfigError("fault_rate must be in [0, 1]")
        if fault_rate > 0 and not faults:
            raise ConfigError("a fault rate needs at least one fault kind")
        self.fault_rate = fault_rate
        self.faults = tuple(faults)
        self.unplug_s = unplug_s
        self.fault_counts: Counter[F] = Counter()
        self.unplugs = 0
        self._rng = np.random.default_rng(seed)
        self._poll_s = poll_s
        self._pty = PtyLink(link, prefix=prefix, name=name)
        self.link = self._pty.link
        self._lock = threading.Lock()
        self._queued: deque[F] = deque()
        self._calls: deque[tuple[Callable[[], object], threading.Event]] = deque()
        self._master: int | None = None
        self._replug_at: float | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._wake_r = self._wake_w = -1
        self._t0 = time.monotonic()

    # --- life cycle --------------------------------------------------------------------------------
    @property
    def path(self) -> str:
        """The stable path to open (a symlink to the current pty slave)."""
        return self._pty.path

    @property
    def device(self) -> str | None:
        """The /dev/pts/N behind `path` (the last one while unplugged)."""
        return self._pty.device

    @property
    def plugged(self) -> bool:
        return self._pty.plugged  # set before the symlink appears

    def start(self) -> Self:
        if self._thread is not None:
            return self
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        self._t0 = time.monotonic()
        self._plug()
        self._thread = threading.Thread(target=self._serve, name=self.thread_name, daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._poke()
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None
        self._unplug_now()
        for fd in (self._wake_r, self._wake_w):
            if fd >= 0:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._wake_r = self._wake_w = -1
        self._pty.close()

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # --- control (any thread) ----------------------------------------------------------------------
    def inject(self, fault: F, times: int = 1) -> None:
        """Spoil the next `times` answers with this fault (before any random ones)."""
        with self._lock:
            self._queued.extend([fault] * times)

    def unplug(self, duration_s: float | None = None) -> None:
        """Close the pty and remove the symlink; a new pty appears at the same path after duration_s
        (default ``unplug_s``). Returns once the pty is closed (the firmware thread does it between two requests)."""
        self._call(lambda: self._unplug_for(self.unplug_s if duration_s is None else duration_s))

    def _call(self, fn: Callable[[], object]) -> None:
        """Run fn on the firmware thread and wait for it (at most 5 s; at once when not started)."""
        done = threading.Event()
        self._calls.append((fn, done))
        self._poke()
        if self._thread is not None and self._thread is not threading.current_thread():
            done.wait(5.0)

    def _poke(self) -> None:
        if self._wake_w < 0:
            return
        try:
            os.write(self._wake_w, b"x")
        except OSError:
            pass

    # --- for the firmware (its own thread) ---------------------------------------------------------
    def _on_bytes(self, data: bytes) -> None:
        """The bytes the host wrote; the subclass answers them."""
        raise NotImplementedError

    def _advance(self) -> None:
        """Called at least every poll_s and before each batch of bytes (a firmware in real time catches up here)."""

    def _on_plug(self) -> None:
        """Called on every new pty (a subclass resets its line state)."""

    def _next_fault(self) -> F | None:
        with self._lock:
            if self._queued:
                return self._queued.popleft()
        if self.fault_rate > 0 and self._rng.random() < self.fault_rate:
            return self.faults[int(self._rng.integers(len(self.faults)))]
        return None

    def _write(self, data: bytes) -> bool:
        """Write all of data to the host; False when the pty is unplugged or gone."""
        view = memoryview(data)
        while view:
            if self._master is None:
                return False
            try:
                n = os.write(self._master, view)
            except OSError:
                return False
            view = view[n:]
        return True

    def _unplug_for(self, duration_s: float) -> None:
        self.unplugs += 1
        self._unplug_now()
        self._replug_at = time.monotonic() + duration_s
        log.debug("%s unplugged for %.2f s", self.thread_name, duration_s)

    # --- the thread ----------------------------------------------------------------------------------
    def _plug(self) -> None:
        self._master = self._pty.plug()
        self._replug_at = None
        self._on_plug()
        log.debug("%s on %s -> %s", self.thread_name, self.link, self.device)

    def _unplug_now(self) -> None:
        self._master = None
        self._pty.unplug()

    def _serve(self) -> None:
        while not self._stop.is_set():
            while self._calls:
                fn, done = self._calls.popleft()
                try:
                    fn()
                except Exception:  # noqa: BLE001 - a failing call must not kill the firmware thread
                    log.exception("%s: a call on the firmware thread failed", self.thread_name)
                done.set()
            self._advance()
            if self._master is None:
                self._wait_for_replug()
                continue
            ready, _, _ = select.select([self._master, self._wake_r], [], [], self._poll_s)
            if self._wake_r in ready:
                self._drain_wake()
            if self._master in ready:
                try:
                    data = os.read(self._master, 4096)
                except OSError:
                    time.sleep(0.01)
                    continue
                self._advance()
                self._on_bytes(data)

    def _wait_for_replug(self) -> None:
        wait = self._poll_s if self._replug_at is None else max(0.0, self._replug_at - time.monotonic())
        if wait > 0:
            select.select([self._wake_r], [], [], min(wait, self._poll_s))
            self._drain_wake()
        elif self._replug_at is not None:
            self._plug()

    def _drain_wake(self) -> None:
        try:
            os.read(self._wake_r, 4096)
        except OSError:  # BlockingIOError when nothing was poked
            pass
