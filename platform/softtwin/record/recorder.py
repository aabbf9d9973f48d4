"""The recorder node: Zenoh receive callback -> bounded queue -> one writer thread.

`log_time` is stamped in the receive callback. The queue holds plain Python
values only (a Zenoh object would keep its receive buffer alive) and is bounded
in messages and bytes, each entry counted as its payload plus
ENTRY_OVERHEAD_BYTES so that the byte bound is about its RSS; when full, the incoming sample is dropped (drop-newest:
what is queued is already ordered and closest to being written) and counted
per key; the counts go on the status key and into `softtwin.stats` of every
file. Replayed samples (see bus.attachment) are skipped and counted unless
`record_replayed` is set.

A write error (a full disk, an unplugged disk) stops writing: the files are
finalized at once with what they hold (a full disk is caught before it leaves
no room for that, see writer.DiskFullError), the reason is in `error` (status key,
stats, the command's exit message) and later samples are counted as
`dropped_write_error`.
"""

from __future__ import annotations

import json
import logging
import threading
import time
import uuid
from collections import Counter, deque
from dataclasses import dataclass, field
from operator import itemgetter
from pathlib import Path
from typing import Callable

import zenoh

from softtwin import keys
from softtwin.bus.attachment import REPLAY_MAGIC, unwrap_replayed
from softtwin.errors import ConfigError
from softtwin.record.clocks import ClockOffsets
from softtwin.record.heap import release_free_heap
from softtwin.record.writer import Received, SessionWriter, WriterConfig

log = logging.getLogger(__name__)
_PUT = zenoh.SampleKind.PUT
# The writer lets a batch build up before taking the GIL: writing one message per
# callback makes the GIL bounce between the Zenoh thread and the writer (measured:
# 85 k msg/s of 64 B with a busy writer; see docs/benchmarks.md for the batched rate).
# It sleeps on a condition the callback signals (at the first sample when idle, at
# _BATCH samples while a batch builds), not by polling.
_BATCH = 1024
#: ... or at this many queued bytes: large samples never make _BATCH of them, and a writer that slept
#: _BATCH_WAIT_S per 4 MiB batch of 1 MiB samples wrote 200 MB/s
_BATCH_BYTES = 1 << 20
_BATCH_WAIT_S = 0.01
#: what a queued sample costs beyond its payload bytes, counted against the byte bound: the Received
#: tuple, its ints, the bytes objects' headers, the attachment, the deque slot and the allocator's
#: rounding (measured with `softtwin bench record`, blocked_memory: see docs/benchmarks.md)
ENTRY_OVERHEAD_BYTES = 448
_new_received = tuple.__new__
_payload_of = itemgetter(2)


@dataclass(frozen=True)
class RecorderConfig:
    writer: WriterConfig
    keyexprs: tuple[str, ...] = (keys.ALL_DATA,)
    exclude: tuple[str, ...] = ()
    queue_max_messages: int = 500_000
    queue_max_bytes: int = 1 << 30
    record_replayed: bool = False
    latched_keyexprs: tuple[str, ...] = ()
    query_latched_timeout_s: float = 0.5
    status_period_s: float = 1.0

    def __post_init__(self) -> None:
        if not self.keyexprs:
            raise ConfigError("give at least one key expression to record")
        for expr in (*self.keyexprs, *self.exclude, *self.latched_keyexprs):
            try:
                zenoh.KeyExpr(expr)
            except Exception:
                raise ConfigError(f"invalid key expression {expr!r}") from None
        if self.queue_max_messages < 1 or self.queue_max_bytes < 1:
            raise ConfigError("queue bounds must be positive")


@dataclass
class _Command:
    verb: str
    done: threading.Event = field(default_factory=threading.Event)
    result: dict = field(default_factory=dict)


class Recorder:
    """Records what it subscribes to until `stop()`; one session, possibly several split files."""

    def __init__(self, session: zenoh.Session, config: RecorderConfig, registry,
                 session_metadata: dict[str, str] | None = None,
                 attachments: list[tuple[str, str, bytes]] = (),
                 clock_ns: Callable[[], int] = time.time_ns) -> None:
        self.config = config
        self._session = session
        self._clock_ns = clock_ns
        self.session_id = uuid.uuid4().hex
        self._include = [zenoh.KeyExpr(e) for e in config.keyexprs]
        self._exclude = [zenoh.KeyExpr(e) for e in config.exclude]
        self._latched_exprs = [zenoh.KeyExpr(e) for e in config.latched_keyexprs]
        # per key seen: None if not recorded, else (key, last Encoding, its str): one str per key, not per
        # sample (str(encoding) is the callback's dearest step); the tuple is swapped whole, so threads agree
        self._routes: dict[str, tuple | None] = {}
        self._clock_every = 8
        self._clock_tick = 0
        self._max_messages = config.queue_max_messages
        self._max_bytes = config.queue_max_bytes
        self._latched_cache: dict[str, bool] = {}
        self._queue: deque = deque()
        self._lock = threading.Lock()
        self._wake = threading.Condition(self._lock)
        self._wake_depth = 0  # while the writer waits: the queue depth at which a callback wakes it
        self.received: Counter[str] = Counter()
        self.dropped_queue_full: Counter[str] = Counter()
        self.skipped_replayed = 0
        self.decode_errors = 0
        self._bytes_in = 0
        self._bytes_out = 0
        self.queue_high_water = 0
        self._trim_heap_pending = False  # a split freed its indexes: trim once the writer has caught up
        self.error: str | None = None
        self.dropped_write_error = 0
        self._finalized_after_error = False
        self.clock_offsets = ClockOffsets(self._clock_every)
        self._commands: deque[_Command] = deque()
        self._stopping = threading.Event()
        self._refusing = False  # the callbacks' copy of _stopping: a plain attribute is cheaper to read
        self._started_monotonic = time.monotonic()
        meta = dict(session_metadata or {})
        meta.setdefault("config", json.dumps(_config_dict(config), sort_keys=True))
        self._writer = SessionWriter(config.writer, registry, self.session_id, meta, attachments,
                                     latched=self._is_latched)
        self.session_id = self._writer.session_id  # a resumed session keeps its id
        self.resumed = self._writer.resumed
        self._thread = threading.Thread(target=self._run, name="recorder-writer", daemon=True)
        self._thread.start()
        # each subscriber's drop callback runs once its last sample went through _on_sample (zenoh-python
        # hands samples to a Python thread: some may still be on their way when undeclare returns)
        self._subs_done = threading.Semaphore(0)
        self._subs = [session.declare_subscriber(e, zenoh.handlers.Callback(self._on_sample, self._subs_done.release))
                      for e in config.keyexprs]
        self._query_latched()

    # -- receive side (zenoh threads) ---------------------------------------
    def _on_sample(self, sample: zenoh.Sample) -> None:
        """The hot path: stamp, copy into plain values, enqueue; everything else happens in the writer.
        Python lines are the cost here (about half a microsecond each on a loaded 2-core machine), so the
        common sample (a recorded key seen before, its last encoding, a timestamp, not replayed) takes the
        fewest; anything else goes to `_on_other_sample`."""
        log_time_ns = self._clock_ns()
        key = str(sample.key_expr)
        route = self._routes.get(key)
        if route is None or sample.kind != _PUT:
            return self._on_other_sample(sample, log_time_ns, key)
        attachment = sample.attachment
        if attachment is not None:
            attachment = attachment.to_bytes()
            if attachment[:4] == REPLAY_MAGIC:
                return self._on_other_sample(sample, log_time_ns, key)
        timestamp = sample.timestamp
        if timestamp is None or sample.encoding != route[1]:
            return self._on_other_sample(sample, log_time_ns, key)
        payload = sample.payload.to_bytes()
        self._clock_tick += 1
        source_id = None if self._clock_tick % self._clock_every else str(timestamp.get_id())
        self._enqueue(route[0], log_time_ns, payload, route[2], attachment,
                      timestamp.get_time_as_ntp64().as_nanos(), source_id)

    def _on_other_sample(self, sample: zenoh.Sample, log_time_ns: int, key: str) -> None:
        """Every case the hot path leaves out: a new key, a key not recorded, a replayed sample, a delete,
        a changed encoding (queued as it is: the writer refuses and counts it), no timestamp."""
        if key in self._routes:
            route = self._routes[key]
        else:
            route = self._routes[key] = (key, None, "") if self._accepts(key) else None
        if route is None:
            return
        attachment = sample.attachment
        if attachment is not None:
            attachment = attachment.to_bytes()
            if attachment[:4] == REPLAY_MAGIC:
                if not self.config.record_replayed:
                    with self._lock:
                        self.skipped_replayed += 1
                    return
                attachment = unwrap_replayed(attachment)[1]
        if sample.kind != _PUT:
            return
        encoding = sample.encoding
        if encoding == route[1]:
            encoding_str = route[2]
        else:
            encoding_str = str(encoding)
            route = self._routes[key] = (route[0], encoding, encoding_str)
        timestamp = sample.timestamp
        source_id = None
        if timestamp is None:
            publish_ns = log_time_ns
        else:
            publish_ns = timestamp.get_time_as_ntp64().as_nanos()
            self._clock_tick += 1
            if not self._clock_tick % self._clock_every:
                source_id = str(timestamp.get_id())
        self._enqueue(route[0], log_time_ns, sample.payload.to_bytes(), encoding_str, attachment, publish_ns,
                      source_id)

    def _enqueue(self, key: str, log_time_ns: int, payload: bytes, encoding: str, attachment: bytes | None,
                 publish_ns: int, source_id: str | None) -> None:
        """Into the bounded queue, or counted as dropped (drop-newest); wakes the writer at its threshold."""
        size = len(payload) + ENTRY_OVERHEAD_BYTES
        with self._lock:
            self.received[key] += 1
            depth = len(self._queue)
            queued_bytes = self._bytes_in - self._bytes_out + size
            if depth >= self._max_messages or queued_bytes > self._max_bytes or self._refusing:
                self.dropped_queue_full[key] += 1
                return
            self._bytes_in += size
            self._queue.append(_new_received(Received, (log_time_ns, key, payload, encoding, attachment,
                                                        publish_ns, source_id)))
            if depth >= self.queue_high_water:
                self.queue_high_water = depth + 1
            if self._wake_depth and (depth >= self._wake_depth - 1 or queued_bytes >= _BATCH_BYTES):
                self._wake_depth = 0
                self._wake.notify()

    def _accepts(self, key: str) -> bool:
        ke = zenoh.KeyExpr(key)
        return (any(i.intersects(ke) for i in self._include)
                and not any(x.intersects(ke) for x in self._exclude))

    def _is_latched(self, key: str) -> bool:
        cached = self._latched_cache.get(key)
        if cached is None:
            parsed = keys.parse_data_key(key)
            cached = False
            if parsed is not None:
                try:
                    cached = keys.stream(parsed[1]).latched
                except keys.InvalidKey:
                    cached = False
            if not cached and self._latched_exprs:
                ke = zenoh.KeyExpr(key)
                cached = any(e.intersects(ke) for e in self._latched_exprs)
            self._latched_cache[key] = cached
        return cached

    def _query_latched(self) -> None:
        """Ask queryables (latched publishers, storages) for the current state of what we record."""
        for expr in self.config.keyexprs:
            try:
                replies = self._session.get(expr, timeout=self.config.query_latched_timeout_s)
                for reply in replies:
                    if reply.ok is not None:
                        self._on_sample(reply.ok)
            except Exception as exc:
                log.warning("latched state query on %s failed: %s", expr, exc)

    # -- writer thread ------------------------------------------------------
    def _run(self) -> None:
        w = self._writer
        queue = self._queue
        while True:
            if self._commands:
                self._do(self._commands.popleft())
                if self._stopping.is_set() and not queue:
                    break
                continue
            if not queue:
                if self._stopping.is_set() and not self._commands:
                    break
                if self._trim_heap_pending:
                    self._trim_heap_pending = False
                    release_free_heap()
                self._guard(lambda: w.flush_if_due(time.monotonic()))
                self._wait_for(1, w.flush_due_in_s(time.monotonic()) if self.error is None else 1.0)
                continue
            if self.error is not None:
                self._discard(queue)
                continue
            if (len(queue) < _BATCH and self._bytes_in - self._bytes_out < _BATCH_BYTES
                    and not self._stopping.is_set()):
                self._wait_for(_BATCH, _BATCH_WAIT_S)
            self._guard(lambda: self._write_batch(queue))

    def _wait_for(self, depth: int, timeout_s: float) -> None:
        """Sleep until the queue holds `depth` samples, a command or stop comes, or `timeout_s` passes."""
        with self._lock:
            if (len(self._queue) >= depth or self._commands or self._stopping.is_set()
                    or (depth > 1 and self._bytes_in - self._bytes_out >= _BATCH_BYTES)):
                return
            self._wake_depth = depth
            self._wake.wait(max(timeout_s, 0.001))
            self._wake_depth = 0

    def _signal(self) -> None:
        with self._lock:
            self._wake.notify()

    def _write_batch(self, queue: deque, max_messages: int = 4 * _BATCH, max_bytes: int = 4 << 20) -> None:
        """Take up to a batch from the queue, write it in one call, then do the time- and size-driven
        file work once."""
        w = self._writer
        depth = len(queue)
        if depth:
            # as many as fit `max_bytes` at the queue's mean entry size: a comprehension, no per-sample test
            mean_bytes = max(1, (self._bytes_in - self._bytes_out) // depth - ENTRY_OVERHEAD_BYTES)
            popleft = queue.popleft
            batch = [popleft() for _ in range(min(depth, max_messages, max(1, max_bytes // mean_bytes)))]
            payload_bytes = sum(map(len, map(_payload_of, batch)))
            try:
                w.write_batch(batch, payload_bytes)
            except OSError:
                self.dropped_write_error += len(batch) - w.batch_consumed
                raise
            finally:
                self._bytes_out += payload_bytes + len(batch) * ENTRY_OVERHEAD_BYTES
            note_clock = self.clock_offsets.note_source
            for rec in batch:
                if rec[6] is not None:
                    note_clock(rec[6], rec[1], rec[0], rec[5])
        if w.due_split():
            self._split()
        w.flush_if_due(time.monotonic())

    def _split(self) -> None:
        self._writer.split(self.stats())
        self._trim_heap_pending = True

    def _discard(self, queue: deque) -> None:
        """After a write error nothing more can be written: account for what was queued."""
        while queue:
            self._bytes_out += len(queue.popleft()[2]) + ENTRY_OVERHEAD_BYTES
            self.dropped_write_error += 1

    def _guard(self, action) -> None:
        """Run a file operation; an OSError (disk full, unplugged disk) stops writing, keeps the process."""
        if self.error is not None:
            return
        try:
            action()
        except OSError as exc:
            path = self._writer.current_path
            self.error = f"writing stopped: {exc.strerror or exc} ({path})"
            log.error("%s", self.error)
            self._finalize_after_error(path)

    def _finalize_after_error(self, path: Path | None) -> None:
        """Finish the files with what they hold, so a stopped recording is readable without recovery."""
        self._finalized_after_error = True
        try:
            files = self._writer.finish(self.stats())
        except OSError as exc:
            self.error += f"; finalizing failed too ({exc.strerror or exc})"
            if path is not None:
                self.error += f": run softtwin recover {path}"
        else:
            self.error += f"; finalized {files[-1].name if files else 'nothing'}"
        log.error("%s", self.error)

    def _do(self, cmd: _Command) -> None:
        w = self._writer
        if cmd.verb == "split":
            if self.error is None:
                before = list(w.files)
                self._guard(self._split)
                cmd.result = {"finished": [str(p) for p in w.files if p not in before]}
        elif cmd.verb == "stop":
            while self._queue and self.error is None:
                self._guard(lambda: self._write_batch(self._queue))
            self._discard(self._queue)
            files: list[Path] = []
            if self._finalized_after_error:
                files = list(w.files)
            else:
                try:
                    files = w.finish(self.stats())
                except OSError as exc:
                    self.error = self.error or f"finalizing failed: {exc.strerror or exc}"
                    log.error("%s", self.error)
                    files = list(w.files)
            cmd.result = {"files": [str(p) for p in files], "error": self.error}
        cmd.done.set()

    def _submit(self, verb: str, timeout_s: float = 60.0) -> dict:
        cmd = _Command(verb)
        if not self._thread.is_alive():
            return {"error": "recorder already stopped"}
        self._commands.append(cmd)
        self._signal()
        if not cmd.done.wait(timeout_s):
            return {"error": f"{verb} timed out after {timeout_s} s"}
        return cmd.result

    # -- control ------------------------------------------------------------
    def split(self) -> dict:
        return self._submit("split")

    def stop(self) -> dict:
        """Stop receiving, write what is queued, finalize every file; returns the file list."""
        for sub in self._subs:
            sub.undeclare()
        deadline = time.monotonic() + 2.0
        for _ in self._subs:  # what was received before the undeclare is recorded, not refused
            self._subs_done.acquire(timeout=max(0.0, deadline - time.monotonic()))
        self._subs = []
        self._refusing = True
        self._stopping.set()
        result = self._submit("stop")
        self._thread.join(timeout=30)
        return result

    @property
    def stopped(self) -> bool:
        return not self._thread.is_alive()

    def stats(self) -> dict[str, str]:
        """Counters as the string map stored in `softtwin.stats`."""
        with self._lock:
            received = dict(self.received)
            dropped = dict(self.dropped_queue_full)
            skipped = self.skipped_replayed
        w = self._writer
        type_changes = w.type_changes.copy()
        gaps, restarts = w.sequence_gaps.copy(), w.sequence_restarts.copy()
        out = {
            "received_total": str(sum(received.values())),
            "written_total": str(w.written_total),
            "dropped_total": str(sum(dropped.values()) + sum(type_changes.values()) + self.dropped_write_error),
            "dropped_queue_full": str(sum(dropped.values())),
            "dropped_type_change": str(sum(type_changes.values())),
            "dropped_write_error": str(self.dropped_write_error),
            # samples that never reached the recorder (lost on the way), from the publishers' sequence numbers
            "sequence_gaps_total": str(sum(gaps.values())),
            "sequence_restarts_total": str(sum(restarts.values())),
            "decode_errors": str(self.decode_errors),
            "skipped_replayed": str(skipped),
            "queue_high_water": str(self.queue_high_water),
            "drop_policy": "drop-newest",
        }
        for key, n in received.items():
            out[f"received.{key}"] = str(n)
        for key, n in dropped.items():
            out[f"dropped.{key}"] = str(n)
        for key, n in type_changes.items():
            out[f"type_change.{key}"] = str(n)
        for key, n in gaps.items():
            out[f"sequence_gap.{key}"] = str(n)
        out.update(self.clock_offsets.stats())
        if w.resumed is not None:
            out["resumed_at_split"] = str(w.resumed.next_index)
        if self.error:
            out["error"] = self.error
        return out

    def status(self) -> dict:
        with self._lock:
            received = sum(self.received.values())
            dropped = sum(self.dropped_queue_full.values())
            depth = len(self._queue)
            queued_bytes = self._bytes_in - self._bytes_out
        return {
            "session_id": self.session_id,
            "recording": not self.stopped and not self._stopping.is_set(),
            "file": str(self._writer.current_path) if self._writer.current_path else None,
            "files_finished": [str(p) for p in self._writer.files],
            "received": received,
            "written": self._writer.written_total,
            "dropped": dropped + self._writer.type_changes_total + self.dropped_write_error,
            "sequence_gaps": sum(self._writer.sequence_gaps.values()),
            "queue_depth": depth,
            "queue_bytes": queued_bytes,
            "bytes_written": self._writer.bytes_written_closed + self._writer.current_bytes,
            "uptime_s": time.monotonic() - self._started_monotonic,
            "error": self.error,
        }


def _config_dict(config: RecorderConfig) -> dict:
    w = config.writer
    return {
        "keyexprs": list(config.keyexprs), "exclude": list(config.exclude), "output": str(w.output),
        "split_size_bytes": w.split_size_bytes, "split_duration_s": w.split_duration_s,
        "compression": w.compression, "chunk_size_bytes": w.chunk_size_bytes,
        "flush_interval_s": w.flush_interval_s, "fsync": w.fsync,
        "queue_max_messages": config.queue_max_messages, "queue_max_bytes": config.queue_max_bytes,
        "record_replayed": config.record_replayed, "drop_policy": "drop-newest",
    }
