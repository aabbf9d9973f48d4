"""The fused chain: a robot's fast stages as direct calls of their pure cores, on the source's thread.

In one process (`softtwin run`, `softtwin demo`) the source hands each `sensors/raw` frame to the
chain (`FusedChain.feed`), which steps the cores one after the other on the message the source built
(ffnn -> shape, pose, or state -> arc): no encode, no Zenoh and no decode between them. The armature
is put first, then the source's frame and the chain's other outputs (markers, spline), so nothing but
the cores' steps stands between the sensor stamp and the armature on the bus. Every output is
still published on its key exactly as a stage node does it (`softtwin.bus.node.StageNode`): the
same message and header stamp, the encoding naming the type, a sequence number per key in the
attachment, congestion control BLOCK, the same counters and diagnostics on `diag/<stage>` about
once a second. So the recorder and every other process see the
same streams, while this process never subscribes to the keys its chain produces.

A stage whose input nobody in the chain produces (no source here: `--source none`, a replay, or
`--stages shape,...` without ffnn) is fed by one subscription on that key, decoded once, and the rest
of the chain runs fused behind it.

What comes after the armature (skinning) runs once every output is out. A core that says it is
heavy (`heavy`: a skin of 20 k vertices or more, 0.3-0.6 ms at 100 k) steps on a thread of its own:
the chain admits the pose on its thread (the core's cheap checks and rate limit, `SkinCore.admit`),
the skin thread deforms, encodes and publishes the admitted poses in order from a bounded queue
(`OWN_THREAD_QUEUE`); when it is full the oldest is dropped and counted. A light one (the demo's 10 k
mesh, 0.1 ms) steps on the chain's thread after the puts: no thread to wait for, nothing dropped.
The stages that are no part of the chain (footage, curvature, viz: `in_receive_thread=False` or side
inputs) stay stage nodes on their own subscriptions, off this thread.

Latency: each chain stage keeps, over the whole run, the time from the header stamp (the sensor
sample's acquisition time) to its outputs published; for the stage that publishes `armature` that is
sensor -> armature published.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from typing import Callable

import zenoh

from softtwin import keys
from softtwin.bus.diagnostics import StageCounters, StepHistogram
from softtwin.bus.node import StageSpec
from softtwin.bus.publisher import StreamPublisher
from softtwin.msgs import header

log = logging.getLogger(__name__)

OWN_THREAD_QUEUE = 4
"""Inputs a stage on its own thread may have waiting (at the 30 Hz mesh rate 130 ms): beyond, the oldest
is dropped and counted (10 robots in one process at load 6 dropped 4 of 2170 meshes with one slot)."""
PRIORITY_STREAM = "armature"
"""The chain's end product (every rig has an armature): put first, its latency is the chain's."""
SOURCE_STREAM = "sensors/raw"
"""What a source hands to the chain (`feed`): every source publishes its frames there."""


def fusable(spec: StageSpec) -> bool:
    """A stage the chain can run: a fast one (it would step in Zenoh's receive thread as a node) with
    no side inputs. Slow stages (image processing) and fan-in stages (viz) stay nodes."""
    return spec.in_receive_thread and not spec.side_inputs


def _stamp_ns(message: dict) -> int | None:
    stamp = (message.get("header") or {}).get("stamp")
    if not stamp:
        return None
    return int(stamp["sec"]) * 1_000_000_000 + int(stamp["nanosec"])


class _Publishing:
    """What a chain stage shares with a stage node: its output publishers, counters and the stamp latency."""

    def __init__(self, session, spec: StageSpec, core, robot: str, registry, clock_ns: Callable[[], int]) -> None:
        self.spec = spec
        self.core = core
        self.counters = StageCounters(spec.name, robot)
        self.latency = StepHistogram()
        """Header stamp -> outputs published, over the whole run (us)."""
        self._clock_ns = clock_ns
        self._outs: dict[str, StreamPublisher] = {}
        try:
            for name in spec.output_streams:
                self._outs[name] = StreamPublisher(session, keys.data_key(robot, name), keys.stream(name).type_name,
                                                   registry)
        except BaseException:
            _Publishing.close(self)
            raise
        self._single = spec.output_streams[0] if len(spec.output_streams) == 1 else None
        self.consumers: dict[str, list] = {}
        """Output stream -> the chain stages that take it, in the order they are fed."""
        self.on_priority: Callable[[dict], None] | None = None
        """Called right after a `PRIORITY_STREAM` message is put (the chain's latency)."""

    def _publish(self, out, step_us: float, after: list | None = None) -> None:
        """Publish each output as a node does, count, then feed the consumers of what was published.

        With `after` (the inline chain), only the chain's end product (`PRIORITY_STREAM`) is put at once;
        the other outputs are put, and the stages on threads of their own fed, when the inline chain has
        finished (`after` is run then), so nothing but the cores' steps stands before the armature."""
        outputs = {self._single: out} if self._single is not None else out
        published: list[tuple[str, dict]] = []
        later: list[tuple[str, dict]] = []
        failed: set[str] = set()
        for name, message in outputs.items():
            if after is not None and name != PRIORITY_STREAM:
                later.append((name, message))
            elif self._put(name, message):
                published.append((name, message))
            else:
                failed.add(name)  # as a node: what was not published feeds nobody

        def finish() -> None:
            published.extend((name, message) for name, message in later if self._put(name, message))
            if not published:
                return
            stamp = _stamp_ns(published[-1][1])
            latency_us = None if stamp is None else (self._clock_ns() - stamp) / 1e3
            if latency_us is not None:
                self.latency.add(latency_us)
            self.counters.record_out(step_us, latency_us)

        if after is None:
            finish()
        else:
            after.append(finish)
        for name, message in outputs.items():
            for consumer in () if name in failed else self.consumers.get(name, ()):
                if after is not None and isinstance(consumer, ChainStage) and name != PRIORITY_STREAM:
                    consumer.handle(message, after)
                elif after is not None:
                    after.append(lambda consumer=consumer, message=message: consumer.handle(message))
                else:
                    consumer.handle(message)

    def _put(self, name: str, message: dict) -> bool:
        try:
            self._outs[name].put(message)
        except (ValueError, KeyError):
            self.counters.record_step_error()
            log.exception("%s: output %s does not encode", self.spec.name, name)
            return False
        if name == PRIORITY_STREAM and self.on_priority is not None:
            self.on_priority(message)
        return True

    def _step(self, fn, arg) -> tuple[object, float] | None:
        t0 = time.perf_counter_ns()
        try:
            out = fn(arg)
        except Exception:
            self.counters.record_step_error()
            log.exception("%s: step failed", self.spec.name)
            return None
        return out, (time.perf_counter_ns() - t0) / 1e3

    def run_summary(self) -> dict:
        """The node's run summary, and the stamp -> published latency over the run."""
        lat = self.latency
        return {**self.counters.run_summary(), "latency_p50_us": lat.percentile(50),
                "latency_p99_us": lat.percentile(99)}

    def close(self) -> None:
        for pub in self._outs.values():
            pub.close()
        self._outs = {}


class ChainStage(_Publishing):
    """A stage stepped on the caller's thread (the source's): step, publish, feed the next stages."""

    def handle(self, message: dict, after: list | None = None) -> None:
        self.counters.record_in()
        stepped = self._step(self.core.step, message)
        if stepped is None:
            return
        out, step_us = stepped
        if out is None:
            self.counters.record_no_output(step_us)
            return
        self._publish(out, step_us, after)


class OwnThreadStage(_Publishing):
    """A chain stage on a thread of its own, fed through a bounded queue (the oldest dropped and counted
    when it is full): a core with `admit` (cheap checks and rate limit, on the chain's thread) has its
    `deform` run there, any other core its `step`."""

    def __init__(self, session, spec: StageSpec, core, robot: str, registry, clock_ns: Callable[[], int]) -> None:
        super().__init__(session, spec, core, robot, registry, clock_ns)
        self._admit = getattr(core, "admit", None)
        self._heavy = getattr(core, "deform", None) if self._admit is not None else core.step
        self._cond = threading.Condition()
        self._pending: deque[tuple[object, float]] = deque()
        self._busy = False
        self._stop = False
        self._thread = threading.Thread(target=self._run, name=f"chain-{spec.name}", daemon=True)
        self._thread.start()

    def handle(self, message: dict) -> None:
        self.counters.record_in()
        admit_us = 0.0
        job = message
        if self._admit is not None:
            stepped = self._step(self._admit, message)
            if stepped is None:
                return
            job, admit_us = stepped
            if job is None:
                self.counters.record_no_output(admit_us)
                return
        with self._cond:
            if len(self._pending) >= OWN_THREAD_QUEUE:
                self._pending.popleft()
                self.counters.record_drop()  # the oldest not skinned yet gives way
            self._pending.append((job, admit_us))
            self._cond.notify()

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._pending and not self._stop:
                    self._cond.wait()
                if not self._pending:
                    return
                job, admit_us = self._pending.popleft()
                self._busy = True
            try:
                stepped = self._step(self._heavy, job)
                if stepped is not None:
                    out, step_us = stepped
                    if out is None:
                        self.counters.record_no_output(admit_us + step_us)
                    else:
                        self._publish(out, admit_us + step_us)
            except Exception:  # a publisher whose session went away: counted, the thread goes on
                self.counters.record_step_error()
                log.exception("%s: publishing failed", self.spec.name)
            finally:
                with self._cond:
                    self._busy = False
                    self._cond.notify_all()

    def idle(self) -> bool:
        with self._cond:
            return not self._pending and not self._busy

    def close(self) -> None:
        """Skin what is pending, stop the thread, then close the publishers."""
        with self._cond:
            self._stop = True
            self._cond.notify_all()
        self._thread.join(timeout=5)
        super().close()


class FusedChain:
    """The fused stages of one robot (`names`, any order: wired by stream) on one session.

    `fed_streams`: what the caller hands to `feed` itself (a source: `sensors/raw`); every other input of
    a chain stage that no chain stage produces gets one subscription (decoded once, then fused).
    """

    def __init__(self, session: zenoh.Session, robot: str, registry, specs: dict[str, StageSpec],
                 cores: dict[str, object], fed_streams: tuple[str, ...] = (),
                 clock_ns: Callable[[], int] = time.time_ns, diag_period_s: float = 1.0) -> None:
        self.robot = robot
        self._registry = registry
        self._clock_ns = clock_ns
        self._diag_period_s = diag_period_s
        self._lock = threading.Lock()
        self._closed = False
        self.stages: list[_Publishing] = []
        self._diags: list[StreamPublisher] = []
        self._subs = []
        self._stop = threading.Event()
        self._diag_thread: threading.Thread | None = None
        try:
            for name, spec in specs.items():
                kind = OwnThreadStage if getattr(cores[name], "heavy", False) else ChainStage
                self.stages.append(kind(session, spec, cores[name], robot, registry, clock_ns))
                self._diags.append(StreamPublisher(session, keys.diag_key(robot, name), keys.DIAG_TYPE, registry))
            self.latency = StepHistogram()
            """Header stamp -> `PRIORITY_STREAM` (armature) put, over the run (us)."""
            for st in self.stages:
                st.on_priority = self._priority_put
            produced = {out for st in self.stages for out in st.spec.output_streams}
            self.heads: dict[str, list[_Publishing]] = {}
            """Input stream -> the stages fed from outside the chain (by `feed` or a subscription)."""
            for st in self.stages:
                stream = st.spec.input_stream
                for other in self.stages:
                    if stream in other.spec.output_streams and other is not st:
                        other.consumers.setdefault(stream, []).append(st)
                if stream not in produced:
                    self.heads.setdefault(stream, []).append(st)
            self.subscribed = tuple(s for s in self.heads if s not in fed_streams)
            """The chain's inputs it subscribes to (none when a source here feeds it)."""
            for stream in self.subscribed:
                self._subs.append(session.declare_subscriber(
                    keys.data_key(robot, stream),
                    zenoh.handlers.Callback(lambda sample, stream=stream: self._on_sample(stream, sample),
                                            indirect=False)))
            self._diag_thread = threading.Thread(target=self._diag_loop, name=f"diag-chain-{robot}", daemon=True)
            self._diag_thread.start()
        except BaseException:
            self.close()
            raise

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(st.spec.name for st in self.stages)

    def feed(self, stream: str, message: dict, publish: Callable[[], object] | None = None) -> None:
        """Step the chain on `message` of `stream`, on this thread. `publish`: the caller's put of `message`
        itself (a source's `sensors/raw`), run right after the armature is put and before the chain's other
        outputs; None: the caller has published it already."""
        consumers = self.heads.get(stream)
        with self._lock:  # one message at a time, outputs in order; close() waits for one in flight
            after: list[Callable[[], object]] = []
            try:
                if consumers and not self._closed:
                    for st in consumers:
                        if isinstance(st, ChainStage):
                            st.handle(message, after)
                        else:
                            after.append(lambda st=st: st.handle(message))
            finally:
                if publish is not None:
                    publish()
                for fn in after:
                    fn()

    def feeder(self, stream: str = SOURCE_STREAM) -> Callable[[dict, Callable[[], object]], None] | None:
        """`feed` bound to `stream`, None if no chain stage takes it (for a source's `fuse`)."""
        if stream not in self.heads:
            return None
        return lambda message, publish=None: self.feed(stream, message, publish)

    def _on_sample(self, stream: str, sample: zenoh.Sample) -> None:
        type_name = keys.stream(stream).type_name
        try:
            message = self._registry.decode(type_name, sample.payload.to_bytes())
        except ValueError as exc:
            for st in self.heads[stream]:
                st.counters.record_in()
                st.counters.record_decode_error()
            log.warning("chain of %s: undecodable %s on %s: %s", self.robot, type_name, sample.key_expr, exc)
            return
        self.feed(stream, message)

    def _priority_put(self, message: dict) -> None:
        stamp = _stamp_ns(message)
        if stamp is not None:
            self.latency.add((self._clock_ns() - stamp) / 1e3)

    def latency_summary(self) -> dict:
        """Header stamp -> armature published (empty if no chain stage publishes one), over the run."""
        for st in self.stages:
            if PRIORITY_STREAM in st.spec.output_streams:
                lat = self.latency
                return {"stream": PRIORITY_STREAM, "stage": st.spec.name, "n": lat.n,
                        "p50_us": lat.percentile(50), "p99_us": lat.percentile(99)}
        return {}

    def idle(self) -> bool:
        """No stage thread has work pending (for draining before a summary)."""
        return all(st.idle() for st in self.stages if isinstance(st, OwnThreadStage))

    def _diag_loop(self) -> None:
        last = time.monotonic()
        while not self._stop.wait(self._diag_period_s):
            now = time.monotonic()
            for st, pub in zip(self.stages, self._diags):
                body = st.counters.snapshot(now - last)
                body["header"] = header(self._clock_ns(), self.robot)
                try:
                    pub.put(body)
                except Exception:
                    log.exception("%s: diagnostics not published", st.spec.name)
            last = now

    def close(self) -> None:
        self._stop.set()
        for sub in self._subs:
            sub.undeclare()
        self._subs = []
        with self._lock:  # a message still in the chain publishes before its publishers go away
            self._closed = True
        if self._diag_thread is not None:
            self._diag_thread.join(timeout=2)
        for st in self.stages:
            st.close()
        for pub in self._diags:
            pub.close()
        self._diags = []
