"""Per-stage counters and step-time percentiles, reported about once a second."""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass, field

import numpy as np

_WINDOW_SAMPLES = 8192
_RUN_SAMPLES = 100_000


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
    _run_step_us: deque = field(default_factory=lambda: deque(maxlen=_RUN_SAMPLES))

    def record_in(self) -> None:
        with self._lock:
            self.in_count += 1
            self._window_in += 1

    def record_out(self, step_us: float, latency_us: float | None) -> None:
        with self._lock:
            self.out_count += 1
            self._window_out += 1
            self._run_step_us.append(step_us)
            if len(self._step_us) < _WINDOW_SAMPLES:
                self._step_us.append(step_us)
                if latency_us is not None:
                    self._latency_us.append(latency_us)

    def record_no_output(self, step_us: float) -> None:
        with self._lock:
            if len(self._step_us) < _WINDOW_SAMPLES:
                self._step_us.append(step_us)

    def run_summary(self) -> dict:
        """Step-time percentiles over the whole run (the last 100 k outputs)."""
        with self._lock:
            steps = np.asarray(self._run_step_us) if self._run_step_us else None
        return {"stage": self.stage, "in": self.in_count, "out": self.out_count, "dropped": self.dropped_count,
                "decode_errors": self.decode_error_count, "step_errors": self.step_error_count,
                "step_p50_us": _pct(steps, 50), "step_p99_us": _pct(steps, 99)}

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
