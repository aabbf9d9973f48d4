"""`softtwin view --live`: softtwin data keys from Zenoh into Rerun, without slowing the pipeline.

The Zenoh callback only stamps the receive time, copies the bytes and enqueues them in a bounded
`IngestQueue` (heavy streams latest-wins per key, the rest first-in first-out dropping the
oldest; every loss counted); mesh frames above `max_mesh_hz` are counted and skipped before their
bytes are copied. One logging thread decodes and logs through the same `Converter` the recordings
use (log time = receive time, publish time = header stamp). The mesh topology is latched: the
viewer queries it at start, and again for any robot whose mesh frames arrive without it.
"""

from __future__ import annotations

import os
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass
from typing import Callable, Iterable

import zenoh

from softtwin import keys
from softtwin.errors import ConfigError
from softtwin.ids import validate_robot_id
from softtwin.view.rate import MeshBudget

HEAVY_STREAMS = frozenset({"mesh", "camera/image"})  # latest-wins: a newer frame replaces a queued one
MESH_STREAMS = frozenset({"mesh", f"{keys.REPROCESSED}/mesh"})
TOPOLOGY = "mesh/topology"
_PUT = zenoh.SampleKind.PUT
FLUSH_PERIOD_S = 0.05  # rows batched into columns reach the viewer at least this often


@dataclass(frozen=True)
class LiveConfig:
    robot: str | None = None          # None: every robot on the bus
    max_mesh_hz: float = 30.0
    queue_max_messages: int = 5000
    latched_timeout_s: float = 2.0
    requery_period_s: float = 1.0     # at most one topology query per robot per period

    def __post_init__(self) -> None:
        if self.robot is not None:
            validate_robot_id(self.robot)
        if not self.max_mesh_hz > 0:
            raise ConfigError(f"--max-mesh-hz must be positive, got {self.max_mesh_hz}")
        if self.queue_max_messages < 1:
            raise ConfigError("the queue bound must be at least one message")

    @property
    def keyexpr(self) -> str:
        return keys.robot_keys(self.robot) if self.robot is not None else keys.ALL_DATA


class IngestQueue:
    """Bounded hand-over from Zenoh threads to the logging thread; losses counted per key."""

    def __init__(self, max_messages: int) -> None:
        self._max = max_messages
        self._cv = threading.Condition()
        self._fifo: deque = deque()      # items (key, encoding, payload, log_time_ns) or a key str: its slot
        self._slots: dict[str, tuple] = {}
        self.replaced: Counter = Counter()      # latest-wins: a queued frame replaced by a newer one
        self.dropped_full: Counter = Counter()  # FIFO full: the oldest dropped

    def put(self, item: tuple, latest_wins: bool) -> None:
        key = item[0]
        with self._cv:
            if latest_wins:
                if key in self._slots:
                    self._slots[key] = item
                    self.replaced[key] += 1
                    return
                self._slots[key] = item
                entry = key
            else:
                entry = item
            if len(self._fifo) >= self._max:
                old = self._fifo.popleft()
                if isinstance(old, str):
                    self._slots.pop(old, None)
                    self.dropped_full[old] += 1
                else:
                    self.dropped_full[old[0]] += 1
            self._fifo.append(entry)
            self._cv.notify()

    def get(self, timeout_s: float) -> tuple | None:
        with self._cv:
            if not self._fifo and not self._cv.wait_for(lambda: bool(self._fifo), timeout_s):
                return None
            entry = self._fifo.popleft()
            return self._slots.pop(entry) if isinstance(entry, str) else entry

    def __len__(self) -> int:
        with self._cv:
            return len(self._fifo)

    def losses(self) -> int:
        with self._cv:
            return sum(self.replaced.values()) + sum(self.dropped_full.values())


def yield_cpu(nice: int, tids: Iterable[int] | None = None, exclude: Iterable[int] = ()) -> None:
    """Threads (default: every thread of this process but `exclude`; Linux niceness is per thread) at
    `nice`; 19 also asks for SCHED_IDLE (run only on CPU time nobody else wants). Best effort."""
    if not nice:
        return
    if tids is None:
        try:
            tids = [int(t) for t in os.listdir("/proc/self/task")]
        except OSError:
            return
    skip = set(exclude)
    for tid in tids:
        if tid in skip:
            continue
        try:
            if os.getpriority(os.PRIO_PROCESS, tid) < nice:
                os.setpriority(os.PRIO_PROCESS, tid, nice)
            if nice >= 19 and hasattr(os, "SCHED_IDLE"):
                os.sched_setscheduler(tid, os.SCHED_IDLE, os.sched_param(0))
        except OSError:
            pass


class LiveViewer:
    """Subscribes to the data keys, queues, and logs on one thread through `converter.add_message`.

    The Zenoh callbacks run at the caller's priority (they must keep up: publishers use BLOCK); the
    logging thread at `logging_nice` (best effort: when it falls behind, the queue drops and counts)."""

    def __init__(self, session: zenoh.Session, converter, config: LiveConfig,
                 clock_ns: Callable[[], int] = time.time_ns, logging_nice: int = 0) -> None:
        self.config = config
        self._logging_nice = logging_nice
        self.converter = converter
        self._session = session
        self._clock_ns = clock_ns
        self.queue = IngestQueue(config.queue_max_messages)
        self._mesh_budget: dict[str, MeshBudget] = {}
        self._lock = threading.Lock()
        self.received: Counter = Counter()
        self.decimated: Counter = Counter()
        self.logged_mesh = 0
        self._mesh_first_ns = self._mesh_last_ns = 0  # monotonic times of the first and last mesh logged
        self._robots_with_topology: set[str] = set()
        self._need_topology: dict[str, float] = {}  # robot -> monotonic time of the last query
        self._stop = threading.Event()
        self._abandon = threading.Event()  # set when draining took too long: the logger stops after its current item
        self._logger = threading.Thread(target=self._log_loop, name="view-logger", daemon=True)
        self._latcher = threading.Thread(target=self._latch_loop, name="view-latched", daemon=True)
        self._logger.start()
        self._sub = session.declare_subscriber(config.keyexpr, self._on_sample)
        self._latcher.start()

    # -- Zenoh threads: stamp, filter, copy, enqueue ----------------------------------------
    def _on_sample(self, sample: zenoh.Sample) -> None:
        t_ns = self._clock_ns()
        if sample.kind != _PUT:
            return
        key = str(sample.key_expr)
        parsed = keys.parse_data_key(key)
        stream = parsed[1] if parsed is not None else ""
        with self._lock:
            self.received[key] += 1
            if stream in MESH_STREAMS:
                if not self._mesh_budget.setdefault(key, MeshBudget(self.config.max_mesh_hz)).take(t_ns):
                    self.decimated[key] += 1
                    return
                if parsed[0] not in self._robots_with_topology:
                    self._need_topology.setdefault(parsed[0], 0.0)
            elif stream == TOPOLOGY:
                self._robots_with_topology.add(parsed[0])
                self._need_topology.pop(parsed[0], None)
        self.queue.put((key, str(sample.encoding), sample.payload.to_bytes(), t_ns),
                       latest_wins=stream in HEAVY_STREAMS or stream in MESH_STREAMS)

    # -- the logging thread --------------------------------------------------------------
    def _log_loop(self) -> None:
        yield_cpu(self._logging_nice, [threading.get_native_id()])
        add = self.converter.add_message
        flushed = time.monotonic()
        while not self._abandon.is_set():
            item = self.queue.get(FLUSH_PERIOD_S)
            if item is None:
                self.converter.flush()
                flushed = time.monotonic()
                if self._stop.is_set():
                    return
                continue
            key, encoding, payload, log_time_ns = item
            stream = add(key, encoding, payload, log_time_ns)
            if time.monotonic() - flushed >= FLUSH_PERIOD_S:
                self.converter.flush()
                flushed = time.monotonic()
            if stream == "mesh":
                t = time.monotonic_ns()
                if self.logged_mesh == 0:
                    self._mesh_first_ns = t
                self._mesh_last_ns = t
                self.logged_mesh += 1
        self.converter.flush()  # abandoned: what was added still reaches the recording stream

    # -- latched state ---------------------------------------------------------------------
    def _query(self, keyexpr: str) -> None:
        try:
            for reply in self._session.get(keyexpr, timeout=self.config.latched_timeout_s):
                if reply.ok is not None:
                    self._on_sample(reply.ok)
        except Exception:  # a session closing under us: the next round (or nobody) asks again
            pass

    def _latch_loop(self) -> None:
        """The current state of latched streams at start; then the topology of robots whose mesh came without it."""
        self._query(self.config.keyexpr)
        while not self._stop.wait(0.2):
            now = time.monotonic()
            with self._lock:
                due = [r for r, t in self._need_topology.items() if now - t >= self.config.requery_period_s]
                for r in due:
                    self._need_topology[r] = now
            for robot in due:
                self._query(keys.data_key(robot, TOPOLOGY))

    # -- the shell's view ------------------------------------------------------------------
    @property
    def total_received(self) -> int:
        with self._lock:
            return sum(self.received.values())

    def mesh_hz(self) -> float:
        span_ns = self._mesh_last_ns - self._mesh_first_ns
        if self.logged_mesh < 2 or span_ns <= 0:
            return 0.0
        return (self.logged_mesh - 1) / (span_ns / 1e9)

    def close(self, drain_timeout_s: float = 30.0) -> None:
        """Stop receiving, log what is queued (for at most `drain_timeout_s`), stop the threads.

        When it returns the logging thread has stopped, so the summary counts exactly what went into the
        recording stream and a flush after it loses nothing the summary claims."""
        try:
            self._sub.undeclare()
        except Exception:
            pass
        self._stop.set()
        self._latcher.join(timeout=self.config.latched_timeout_s + 1)
        self._logger.join(timeout=drain_timeout_s)
        if self._logger.is_alive():
            self._abandon.set()
            self._logger.join()

    def summary(self) -> dict:
        stats = self.converter.stats
        bad = {k: v for k, v in stats.skipped.items() if k.startswith(("undecodable", "not CDR", "malformed"))}
        with self._lock:
            received, decimated = sum(self.received.values()), sum(self.decimated.values())
            topology = sorted(self._robots_with_topology)
        return {"received": received, "logged_messages": stats.messages,
                "logged_samples": sum(stats.logged.values()), "entities": len(set(stats.logged) | set(stats.static)),
                "mesh_logged": self.logged_mesh, "mesh_hz": round(self.mesh_hz(), 2),
                "mesh_decimated": decimated, "dropped_replaced": sum(self.queue.replaced.values()),
                "dropped_queue_full": sum(self.queue.dropped_full.values()),
                "undecodable": sum(bad.values()), "skipped": dict(stats.skipped), "topology_robots": topology}
