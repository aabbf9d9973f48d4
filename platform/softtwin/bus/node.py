"""A stage node: subscribe, decode, `step`, encode, publish, diagnostics about once a second.

The core is any object with `step(message: dict) -> dict | None`; the node is
the only part that knows about Zenoh, so the same core runs live, in one
process for all stages, or offline over a recording.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from typing import Callable, Protocol

import zenoh

from softtwin import keys
from softtwin.bus.diagnostics import StageCounters
from softtwin.bus.publisher import StreamPublisher
from softtwin.msgs import header

log = logging.getLogger(__name__)


class StageCore(Protocol):
    def step(self, message: dict) -> dict | None: ...


@dataclass(frozen=True)
class StageSpec:
    """What a node wires: its name, the stream it reads and the streams it writes.

    With one output stream `step` returns that message; with several it returns
    a mapping stream -> message.
    """

    name: str
    input_stream: str
    output_streams: tuple[str, ...]
    in_receive_thread: bool = True
    """Step in Zenoh's receive thread (lowest latency; in one process the publisher's put runs the
    step). Slow stages (image processing) set False and step in a Python callback thread instead."""

    def __post_init__(self) -> None:
        keys.stream(self.input_stream)
        if not self.output_streams:
            raise ValueError(f"stage {self.name} has no output stream")
        for out in self.output_streams:
            keys.stream(out)
        keys.diag_key("check", self.name)


class StageNode:
    """Runs one stage core for one robot on the bus."""

    def __init__(self, session: zenoh.Session, spec: StageSpec, core: StageCore, robot: str, registry,
                 clock_ns: Callable[[], int] = time.time_ns, diag_period_s: float = 1.0) -> None:
        self.spec = spec
        self.robot = robot
        self._core = core
        self._registry = registry
        self._clock_ns = clock_ns
        self._diag_period_s = diag_period_s
        self.in_type = keys.stream(spec.input_stream).type_name
        self.counters = StageCounters(spec.name, robot)
        self._step_lock = threading.Lock()
        self._outs = {name: StreamPublisher(session, keys.data_key(robot, name), keys.stream(name).type_name, registry)
                      for name in spec.output_streams}
        self._single = spec.output_streams[0] if len(spec.output_streams) == 1 else None
        self._diag = StreamPublisher(session, keys.diag_key(robot, spec.name), keys.DIAG_TYPE, registry)
        self._stop = threading.Event()
        self._diag_thread = threading.Thread(target=self._diag_loop, name=f"diag-{spec.name}", daemon=True)
        self._diag_thread.start()
        self._closed = False
        # indirect=False: step in Zenoh's receive thread, no hop through a Python thread. Measured with
        # `softtwin bench pipeline`: process-per-stage latency p50 1.06 -> 0.89-0.92 ms, p99 3.4 -> 2.3-2.7 ms.
        self._sub = session.declare_subscriber(
            keys.data_key(robot, spec.input_stream),
            zenoh.handlers.Callback(self._on_sample, indirect=not spec.in_receive_thread))

    def _on_sample(self, sample: zenoh.Sample) -> None:
        with self._step_lock:  # one sample at a time, outputs in order; close() waits for an in-flight one
            if self._closed:
                return
            self._handle(sample)

    def _handle(self, sample: zenoh.Sample) -> None:
        self.counters.record_in()
        try:
            message = self._registry.decode(self.in_type, sample.payload.to_bytes())
        except ValueError as exc:
            self.counters.record_decode_error()
            log.warning("%s: undecodable %s on %s: %s", self.spec.name, self.in_type, sample.key_expr, exc)
            return
        t0 = time.perf_counter_ns()
        try:
            out = self._core.step(message)
        except Exception:
            self.counters.record_step_error()
            log.exception("%s: step failed", self.spec.name)
            return
        step_us = (time.perf_counter_ns() - t0) / 1e3
        if out is None:
            self.counters.record_no_output(step_us)
            return
        outputs = {self._single: out} if self._single is not None else out
        last = None
        for name, message in outputs.items():
            try:
                self._outs[name].put(message)
                last = message
            except (ValueError, KeyError):
                self.counters.record_step_error()
                log.exception("%s: output %s does not encode", self.spec.name, name)
        if last is not None:
            self.counters.record_out(step_us, self._latency_us(last))

    def _latency_us(self, out: dict) -> float | None:
        stamp = out.get("header", {}).get("stamp")
        if not stamp:
            return None
        return (self._clock_ns() - (int(stamp["sec"]) * 1_000_000_000 + int(stamp["nanosec"]))) / 1e3

    def _diag_loop(self) -> None:
        last = time.monotonic()
        while not self._stop.wait(self._diag_period_s):
            now = time.monotonic()
            body = self.counters.snapshot(now - last)
            last = now
            body["header"] = header(self._clock_ns(), self.robot)
            try:
                self._diag.put(body)
            except Exception:
                log.exception("%s: diagnostics not published", self.spec.name)

    def close(self) -> None:
        self._stop.set()
        self._sub.undeclare()
        with self._step_lock:  # a sample still in step() publishes before its publishers go away
            self._closed = True
        self._diag_thread.join(timeout=2)
        for pub in self._outs.values():
            pub.close()
        self._diag.close()


