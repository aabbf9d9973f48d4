"""Fixed-rate ticks of one or several sources on one thread, each on its own absolute schedule.

The robots of one `softtwin run` process share one `Pacer` and tick at staggered phases. With a
thread per robot, ten source threads queue for the one interpreter lock: measured here with 10
robots at 100 Hz, 1.9 ms of CPU per tick, 70 Hz reached and 11 ms p50 sensor -> armature; from one
thread the same work takes 1.0 ms per tick and every robot keeps 100 Hz (docs/benchmarks.md).

The pacer waits on a condition, not `time.sleep`: under libfaketime (the clock-offset fault test)
Python's sleep can fail with EINVAL, and a stop or a new task is seen at once.
"""

from __future__ import annotations

import heapq
import itertools
import logging
import threading
import time
from typing import Callable

log = logging.getLogger(__name__)

RESYNC_S = 1.0
"""A task more than this far behind its schedule starts a new one from now (no burst of catch-up ticks)."""


class PacedTask:
    """One periodic tick of a `Pacer`: `tick(i)` with i = 0, 1, 2, ... at `t0 + i * period`, where `t0` is
    `phase` periods after the task was added."""

    def __init__(self, rate_hz: float, tick: Callable[[int], None], phase: float) -> None:
        if not rate_hz > 0:
            raise ValueError(f"a paced task needs a positive rate, got {rate_hz!r}")
        self.period_s = 1.0 / rate_hz
        self.tick = tick
        self.phase = phase % 1.0
        self.index = 0
        self.t0 = 0.0
        self.cancelled = False


class Pacer:
    """Runs the ticks of its tasks on one thread, in order of their due times."""

    def __init__(self, name: str = "pacer") -> None:
        self._cond = threading.Condition()
        self._heap: list[tuple[float, int, PacedTask]] = []
        self._order = itertools.count()
        self._running: PacedTask | None = None
        self._stopped = False
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def add(self, rate_hz: float, tick: Callable[[int], None], phase: float = 0.0) -> PacedTask:
        """Tick `tick` at `rate_hz`, the first tick `phase` (0-1) of a period after now."""
        task = PacedTask(rate_hz, tick, phase)
        with self._cond:
            task.t0 = time.perf_counter() + task.phase * task.period_s
            heapq.heappush(self._heap, (task.t0, next(self._order), task))
            self._cond.notify()
        return task

    def remove(self, task: PacedTask) -> None:
        """No tick of `task` starts after this returns, and one in progress (on another thread) has ended."""
        with self._cond:
            task.cancelled = True
            self._heap = [entry for entry in self._heap if entry[2] is not task]
            heapq.heapify(self._heap)
            if threading.current_thread() is not self._thread:
                while self._running is task:
                    self._cond.wait()

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        with self._cond:
            self._stopped = True
            self._cond.notify_all()
        if self._thread.ident is not None and threading.current_thread() is not self._thread:
            self._thread.join(timeout=5)

    def _run(self) -> None:
        cond = self._cond
        while True:
            with cond:
                while not self._stopped:
                    if self._heap:
                        delay = self._heap[0][0] - time.perf_counter()
                        if delay <= 0:
                            break
                        cond.wait(delay)
                    else:
                        cond.wait()
                if self._stopped:
                    return
                _, _, task = heapq.heappop(self._heap)
                self._running = task
            try:
                task.tick(task.index)
            except Exception:
                log.exception("paced tick failed")
            with cond:
                self._running = None
                cond.notify_all()
                if task.cancelled:
                    continue
                task.index += 1
                due = task.t0 + task.index * task.period_s
                if time.perf_counter() - due > RESYNC_S:
                    task.t0 = time.perf_counter() - task.index * task.period_s
                    due = task.t0 + task.index * task.period_s
                heapq.heappush(self._heap, (due, next(self._order), task))


class PacedLoop:
    """One source's fixed-rate loop: a task on a shared `Pacer` (`start(pacer)`), else on a pacer of its own."""

    def __init__(self, rate_hz: float, tick: Callable[[int], None], name: str) -> None:
        self.rate_hz = rate_hz
        self._tick = tick
        self._name = name
        self.phase = 0.0
        """The first tick `phase` periods after the start (0-1): robots in one process tick staggered."""
        self._pacer: Pacer | None = None
        self._task: PacedTask | None = None
        self._own = False

    def start(self, pacer: Pacer | None = None) -> None:
        self._own = pacer is None
        self._pacer = Pacer(self._name) if pacer is None else pacer
        self._task = self._pacer.add(self.rate_hz, self._tick, self.phase)
        if self._own:
            self._pacer.start()

    def stop(self) -> None:
        """No tick after this returns (a loop that never started has nothing to stop)."""
        if self._task is not None:
            self._pacer.remove(self._task)
            self._task = None
        if self._own:
            self._pacer.stop()
            self._own = False
