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


class FanInCore(StageCore, Protocol):
    """A core with side inputs (`StageSpec.side_inputs`): the latest of each is fed, `step` runs on the input."""

    def feed(self, stream: str, message: dict) -> None: ...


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
    side_inputs: tuple[str, ...] = ()
    """Streams handed to the core's `feed(stream, message)` (a `FanInCore`) between steps; latched
    ones (mesh/topology) are also queried at start and until they arrive."""

    def __post_init__(self) -> None:
        keys.stream(self.input_stream)
        for side in self.side_inputs:
            keys.stream(side)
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
        self._closed = False
        self._session = session
        self._side_types = {name: keys.stream(name).type_name for name in spec.side_inputs}
        self._latched_missing = {name for name in spec.side_inputs if keys.stream(name).latched}
        self._side_subs = [session.declare_subscriber(
            keys.data_key(robot, name),
            zenoh.handlers.Callback(lambda sample, name=name: self._on_side(name, sample),
                                    indirect=not spec.in_receive_thread)) for name in spec.side_inputs]
        # indirect=False: step in Zenoh's receive thread, no hop through a Python thread. Measured with
        # `softtwin bench pipeline`: process-per-stage latency p50 1.06 -> 0.89-0.92 ms, p99 3.4 -> 2.3-2.7 ms.
        self._sub = session.declare_subscriber(
            keys.data_key(robot, spec.input_stream),
            zenoh.handlers.Callback(self._on_sample, indirect=not spec.in_receive_thread))
        self._diag_thread = threading.Thread(target=self._diag_loop, name=f"diag-{spec.name}", daemon=True)
        self._diag_thread.start()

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

    def _on_side(self, stream: str, sample: zenoh.Sample) -> None:
        with self._step_lock:
            if self._closed:
                return
            try:
                message = self._registry.decode(self._side_types[stream], sample.payload.to_bytes())
            except ValueError as exc:
                self.counters.record_decode_error()
                log.warning("%s: undecodable %s on %s: %s", self.spec.name, stream, sample.key_expr, exc)
                return
            self._latched_missing.discard(stream)
            try:
                self._core.feed(stream, message)
            except Exception:
                self.counters.record_step_error()
                log.exception("%s: feeding %s failed", self.spec.name, stream)

    def _query_latched(self) -> None:
        """Ask for the latched side inputs not seen yet (their publisher may have started first)."""
        with self._step_lock:
            missing = sorted(self._latched_missing)
        for stream in missing:
            try:
                for reply in self._session.get(keys.data_key(self.robot, stream), timeout=1.0):
                    if reply.ok is not None:
                        self._on_side(stream, reply.ok)
            except Exception:  # a session closing under us: nobody needs the answer
                return

    def _latency_us(self, out: dict) -> float | None:
        stamp = out.get("header", {}).get("stamp")
        if not stamp:
            return None
        return (self._clock_ns() - (int(stamp["sec"]) * 1_000_000_000 + int(stamp["nanosec"]))) / 1e3

    def _diag_loop(self) -> None:
        last = time.monotonic()
        self._query_latched()
        while not self._stop.wait(self._diag_period_s):
            self._query_latched()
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
        for sub in self._side_subs:
            sub.undeclare()
        with self._step_lock:  # a sample still in step() publishes before its publishers go away
            self._closed = True
        self._diag_thread.join(timeout=2)
        for pub in self._outs.values():
            pub.close()
        self._diag.close()


