"""Per-stage counters and step-time percentiles, reported about once a second."""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field

import numpy as np

_WINDOW_SAMPLES = 8192
_BIN_MIN_US = 0.1
_BIN_RATIO = 1.02
_BINS = 1000  # 0.1 us x 1.02^1000: up to 40 s
_LOG_RATIO = math.log(_BIN_RATIO)


class StepHistogram:
    """Step times over the whole run in fixed memory: log-spaced bins 2 % wide from 0.1 us to 40 s.

    A list of every step time (it was a 100 k deque per counter) grew a `softtwin run` serving 5 robots
    by 50 MB over a 30-minute soak and never stopped for a stage at 10 Hz."""

    def __init__(self) -> None:
        self.counts = [0] * _BINS
        self.n = 0

    def add(self, step_us: float) -> None:
        if step_us > _BIN_MIN_US:
            x = math.log(step_us / _BIN_MIN_US) / _LOG_RATIO
            k = int(x) if x < _BINS else _BINS - 1  # inf too (a NaN fails the test above: first bin)
        else:
            k = 0
        self.counts[k] += 1
        self.n += 1

    def percentile(self, q: float) -> float:
        """The q-th percentile, as the geometric middle of its bin (within 1 %); 0.0 when empty."""
        if not self.n:
            return 0.0
        rank = max(1, math.ceil(q / 100.0 * self.n))
        k = int(np.searchsorted(np.cumsum(self.counts), rank))
        return _BIN_MIN_US * _BIN_RATIO ** (k + 0.5) if k > 0 else _BIN_MIN_US


@dataclass
class CoreCounters:
    """What a stage core counts beside its node: frames in, messages out, the core's own reasons for a
    frame that gave nothing (a subclass's fields), and ``extra`` for counts a core only knows at run time."""

    frames: int = 0
    out: int = 0
    extra: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k != "extra"} | self.extra


@dataclass
class StageCounters:
    """Counters of one stage; thread-safe, cheap on the hot path (a lock and list appends)."""

    stage: str
    robot: str
    in_count: int = 0
    out_count: int = 0
    dropped_count: int = 0
    decode_error_count: int = 0
    step_error_count: int = 0
    _step_us: list[float] = field(default_factory=list)
    _latency_us: list[float] = field(default_factory=list)
    _lock: threading.Lock = field(default_factory=threading.Lock)
    _window_in: int = 0
    _window_out: int = 0
    _run_steps: StepHistogram = field(default_factory=StepHistogram)

    def record_in(self) -> None:
        with self._lock:
            self.in_count += 1
            self._window_in += 1

    def record_out(self, step_us: float, latency_us: float | None) -> None:
        with self._lock:
            self.out_count += 1
            self._window_out += 1
            self._run_steps.add(step_us)
            if len(self._step_us) < _WINDOW_SAMPLES:
                self._step_us.append(step_us)
                if latency_us is not None:
                    self._latency_us.append(latency_us)

    def record_no_output(self, step_us: float) -> None:
        with self._lock:
            if len(self._step_us) < _WINDOW_SAMPLES:
                self._step_us.append(step_us)

    def run_summary(self) -> dict:
        """Step-time percentiles over the whole run (every output, to within 1 %)."""
        with self._lock:
            p50, p99 = self._run_steps.percentile(50), self._run_steps.percentile(99)
        return {"stage": self.stage, "in": self.in_count, "out": self.out_count, "dropped": self.dropped_count,
                "decode_errors": self.decode_error_count, "step_errors": self.step_error_count,
                "step_p50_us": p50, "step_p99_us": p99}

    def record_drop(self) -> None:
        with self._lock:
            self.dropped_count += 1

    def record_decode_error(self) -> None:
        with self._lock:
            self.decode_error_count += 1

    def record_step_error(self) -> None:
        with self._lock:
            self.step_error_count += 1

    def snapshot(self, window_s: float) -> dict:
        """A StageDiagnostics message body for the last window; resets the window."""
        with self._lock:
            step = np.asarray(self._step_us) if self._step_us else None
            lat = np.asarray(self._latency_us) if self._latency_us else None
            n_in, n_out = self._window_in, self._window_out
            self._step_us, self._latency_us = [], []
            self._window_in = self._window_out = 0
            totals = dict(in_count=self.in_count, out_count=self.out_count,
                          dropped_count=self.dropped_count, decode_error_count=self.decode_error_count,
                          step_error_count=self.step_error_count)
        window_s = max(window_s, 1e-9)
        return {
            "stage": self.stage,
            "robot": self.robot,
            "window_s": window_s,
            **totals,
            "rate_in_hz": n_in / window_s,
            "rate_out_hz": n_out / window_s,
            "step_time_p50_us": _pct(step, 50),
            "step_time_p99_us": _pct(step, 99),
            "latency_p50_us": _pct(lat, 50),
            "latency_p99_us": _pct(lat, 99),
        }


def _pct(values: np.ndarray | None, q: float) -> float:
    return float(np.percentile(values, q)) if values is not None and values.size else 0.0
