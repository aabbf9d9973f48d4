"""The player: publishes a timeline on the bus at a rate, with pause, seek and loop.

Timing: each sample is due at `t0 + (log_time - start) / rate`; the player
sleeps until shortly before and spins the last 300 us, and records its
lateness (actual - due) so p50/p99 can be reported. The mcap reader parses a
whole chunk at once (a 1 MiB chunk of 64 B messages: tens of ms), so at a
paced rate a read-ahead thread runs the timeline a bounded lead in front of
the schedule; the first sample is read and every key's publisher declared
before the clock starts; the interpreter's switch interval is lowered while
playing so that the play loop gets the GIL back from the reader within
0.5 ms of its wake-up, not 5 ms. Every sample goes out
with its recorded payload and encoding and its attachment wrapped as
replayed (bus.attachment), so recorders skip it unless asked.
"""

from __future__ import annotations

import logging
import re
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass

import numpy as np
import zenoh

from softtwin.bus.attachment import wrap_replayed
from softtwin.errors import ConfigError
from softtwin.replay.timeline import ReplaySample, Timeline

log = logging.getLogger(__name__)
_SPIN_S = 300e-6
#: the GIL hand-over bound while playing at a paced rate (CPython's default is 5 ms)
_SWITCH_INTERVAL_S = 0.0005
_AHEAD_MAX_SAMPLES = 8192
_AHEAD_MAX_BYTES = 64 << 20
_PREFIX = re.compile(r"[A-Za-z0-9_-]+(/[A-Za-z0-9_-]+)*")


@dataclass(frozen=True)
class ReplayConfig:
    rate: float = 1.0
    as_fast_as_possible: bool = False
    start_s: float = 0.0
    end_s: float | None = None
    loop: bool = False
    prefix: str | None = None

    def __post_init__(self) -> None:
        if not 0.01 <= self.rate <= 100:
            raise ConfigError(f"rate must be between 0.01 and 100, got {self.rate}")
        if self.start_s < 0:
            raise ConfigError("--start must be >= 0 (seconds from the recording's start)")
        if self.end_s is not None and self.end_s <= self.start_s:
            raise ConfigError("--end must be after --start")
        if self.prefix is not None and not _PREFIX.fullmatch(self.prefix):
            raise ConfigError(f"invalid prefix {self.prefix!r}: key chunks of [A-Za-z0-9_-], no wildcards")


class Player:
    """Plays a timeline once (or in a loop); controllable from other threads."""

    def __init__(self, session: zenoh.Session, timeline: Timeline, config: ReplayConfig) -> None:
        self._session = session
        self.timeline = timeline
        self.config = config
        self.rate = config.rate
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._encodings: dict[str, zenoh.Encoding] = {}
        self._lock = threading.Lock()
        self._paused = threading.Event()
        self._resumed = threading.Event()
        self._resumed.set()
        self._stop = threading.Event()
        self._seek_to_ns: int | None = None
        self.lateness_us: deque[float] = deque(maxlen=1_000_000)
        self.published = 0
        self.loops = 0
        self.position_ns = self._start_ns
        self.finished = threading.Event()

    @property
    def _start_ns(self) -> int:
        return self.timeline.start_ns + int(self.config.start_s * 1e9)

    @property
    def _end_ns(self) -> int | None:
        return None if self.config.end_s is None else self.timeline.start_ns + int(self.config.end_s * 1e9)

    def _key(self, key: str) -> str:
        return f"{self.config.prefix}/{key}" if self.config.prefix else key

    def _publisher(self, key: str) -> zenoh.Publisher:
        pub = self._publishers.get(key)
        if pub is None:
            pub = self._publishers[key] = self._session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK)
        return pub

    def _publish(self, s: ReplaySample) -> None:
        key = self._key(s.key)
        pub = self._publishers.get(key) or self._publisher(key)
        enc = self._encodings.get(s.encoding)
        if enc is None:
            enc = self._encodings[s.encoding] = zenoh.Encoding(s.encoding)
        pub.put(s.payload, encoding=enc, attachment=wrap_replayed(s.attachment))
        self.published += 1

    # -- control (any thread) -------------------------------------------------
    def pause(self) -> None:
        self._paused.set()
        self._resumed.clear()

    def resume(self) -> None:
        self._paused.clear()
        self._resumed.set()

    def seek(self, offset_s: float) -> None:
        """Jump to `offset_s` from the recording's start; the latest value of each key is re-emitted first."""
        if not 0 <= offset_s <= self.timeline.duration_s + 1e-9:
            raise ConfigError(f"seek offset must be within 0..{self.timeline.duration_s:.3f} s")
        with self._lock:
            self._seek_to_ns = self.timeline.start_ns + int(offset_s * 1e9)

    def set_rate(self, rate: float) -> None:
        if not 0.01 <= rate <= 100:
            raise ConfigError(f"rate must be between 0.01 and 100, got {rate}")
        with self._lock:
            self.rate = rate
            self._seek_to_ns = self.position_ns

    def stop(self) -> None:
        self._stop.set()
        self._resumed.set()

    def status(self) -> dict:
        lat = self.lateness_summary()
        return {
            "state": "finished" if self.finished.is_set() else ("paused" if self._paused.is_set() else "playing"),
            "position_s": (self.position_ns - self.timeline.start_ns) / 1e9,
            "duration_s": self.timeline.duration_s,
            "rate": "max" if self.config.as_fast_as_possible else self.rate,
            "published": self.published,
            "loops": self.loops,
            **lat,
        }

    def lateness_summary(self) -> dict:
        if not self.lateness_us:
            return {"lateness_p50_us": None, "lateness_p99_us": None, "lateness_max_us": None}
        a = np.asarray(self.lateness_us)
        return {"lateness_p50_us": float(np.percentile(a, 50)), "lateness_p99_us": float(np.percentile(a, 99)),
                "lateness_max_us": float(a.max())}

    # -- the play loop ---------------------------------------------------------
    def run(self) -> None:
        """Play until the end (or forever with loop) or until stop()."""
        try:
            start = self._start_ns
            while not self._stop.is_set():
                next_start = self._play_from(start, emit_state=start > self.timeline.start_ns)
                if next_start is not None:
                    start = next_start
                    continue
                if not self.config.loop:
                    break
                self.loops += 1
                start = self._start_ns
        finally:
            self.finished.set()

    def _play_from(self, start_ns: int, emit_state: bool) -> int | None:
        """Plays from start_ns; returns a new start if a seek interrupted, None at the end."""
        if emit_state:
            for s in self.timeline.latest_before(start_ns):
                self._publish(s)
        afap = self.config.as_fast_as_possible
        samples = self.timeline.samples(start_ns, self._end_ns)
        if afap:
            return self._play(iter(samples).__next__, start_ns, afap)
        for topic in self.timeline.topics():
            self._publisher(self._key(topic))
        ahead = _ReadAhead(samples)
        switch_s = sys.getswitchinterval()
        sys.setswitchinterval(min(switch_s, _SWITCH_INTERVAL_S))
        try:
            return self._play(ahead.next, start_ns, afap)
        finally:
            sys.setswitchinterval(switch_s)
            ahead.close()

    def _play(self, next_sample, start_ns: int, afap: bool) -> int | None:
        try:
            s = next_sample()  # the first read (index, first chunk) happens before the clock starts
        except StopIteration:
            return None
        t0 = time.perf_counter()
        rate = self.rate
        publish = self._publish
        lateness = self.lateness_us
        perf = time.perf_counter
        while True:
            if self._stop.is_set():
                return None
            if self._paused.is_set():
                paused_at = perf()
                self._resumed.wait()
                t0 += perf() - paused_at
            if self._seek_to_ns is not None:
                with self._lock:
                    target, self._seek_to_ns = self._seek_to_ns, None
                return target
            if not afap:
                due = t0 + (s.log_time_ns - start_ns) / 1e9 / rate
                now = perf()
                if due - now > _SPIN_S:
                    time.sleep(due - now - _SPIN_S)
                while perf() < due:
                    pass
                publish(s)
                lateness.append((perf() - due) * 1e6)
            else:
                publish(s)
            self.position_ns = s.log_time_ns
            try:
                s = next_sample()
            except StopIteration:
                return None

    def close(self) -> None:
        for pub in self._publishers.values():
            pub.undeclare()
        self._publishers.clear()


class _ReadAhead:
    """Runs a sample iterator in a thread of its own, at most a bounded lead (samples, bytes) ahead.

    `next()` is called by the play loop only; the lead counters are each written by one thread."""

    def __init__(self, samples, max_samples: int = _AHEAD_MAX_SAMPLES, max_bytes: int = _AHEAD_MAX_BYTES) -> None:
        self._queue: deque[ReplaySample] = deque()
        self._max_samples = max_samples
        self._max_bytes = max_bytes
        self._bytes_in = 0
        self._bytes_out = 0
        self._ready = threading.Condition()
        self._waiting = False
        self._done = False
        self._stop = False
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._fill, args=(samples,), name="replay-read-ahead", daemon=True)
        self._thread.start()

    def _fill(self, samples) -> None:
        queue = self._queue
        try:
            for s in samples:
                while (len(queue) >= self._max_samples or self._bytes_in - self._bytes_out > self._max_bytes) \
                        and not self._stop:
                    time.sleep(0.005)
                if self._stop:
                    break
                self._bytes_in += len(s.payload)
                queue.append(s)
                if self._waiting:
                    with self._ready:
                        self._ready.notify()
        except BaseException as exc:
            self._error = exc
        finally:
            samples.close()
            self._done = True
            with self._ready:
                self._ready.notify()

    def next(self) -> ReplaySample:
        """The next sample; StopIteration at the end; a reading error is raised here."""
        queue = self._queue
        while True:
            try:
                s = queue.popleft()
            except IndexError:
                if self._done and not queue:
                    if self._error is not None:
                        raise self._error
                    raise StopIteration from None
                with self._ready:
                    self._waiting = True
                    if not queue and not self._done:
                        self._ready.wait(0.01)
                    self._waiting = False
                continue
            self._bytes_out += len(s.payload)
            return s

    def close(self) -> None:
        self._stop = True
        self._thread.join(timeout=5)
