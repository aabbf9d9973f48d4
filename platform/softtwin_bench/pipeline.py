"""`softtwin bench pipeline`: the reconstruction pipeline's latency and throughput, beside the paper's figures.

Measured in one run (`run_pipeline_bench`):

a. **steps**: the stage cores' `step` per call on realistic messages (virtual-actuator frames,
   the network's markers, the shape stage's armature): ffnn, shape, skin at `skin_vertices`
   (100 k by default), and the holistic variant: the pose stage's step with a trained end-to-end
   model (`calibrate --end-to-end`, given or trained for the run on the virtual actuator; never
   random weights), beside its bare parts (the network call, the forward kinematics to the bone
   poses) and sensor -> armature in one process through it; median and p99 in us. ffnn and shape also
   once per 5 ms (each call after a sleep, as at 200 Hz): what a cold CPU costs, the case
   `--cpu-dma-latency` is for.
b. **in_process**: sensor to armature in one process, by calling the cores directly: decode the
   SensorFrame bytes -> ffnn -> shape -> encode the ArmaturePose (and, as the live nodes do,
   also encoding markers and spline); p50/p99 in us.
c. **zenoh**: one process per stage over Zenoh on loopback: `softtwin stage ffnn` and
   `softtwin stage shape` as subprocesses (no multicast, explicit TCP endpoints in a full mesh,
   `OPENBLAS_NUM_THREADS=1`), SensorFrames fed from this process at `rate_hz` (stamp = send
   time, taken before encoding, as the sources do), the armature subscribed here; latency from
   the header stamp to receipt, p50/p99, and drops (sent vs received).
d. **robots**: `robots` robots at `robots_rate_hz` each, one `softtwin stage ffnn` and one
   `softtwin stage shape` process per robot (a stage process serves one robot), sends staggered
   so the aggregate is an even `robots * robots_rate_hz`; drops and latency over all robots.
e. **fused**: the fused chain of `softtwin run` and `softtwin demo` (``softtwin.pipeline.fused``) on a
   Zenoh session, every output recorded by a `softtwin record` process: at `fused_rate_hz` a frame is
   stamped and handed to the chain with its `sensors/raw` put, as a source does; sensor stamp ->
   armature published (put returned), p50/p99. Beside it, in the same run and at the same pace (the
   ticks alternate), the bare core steps on the same frames: ffnn.step + shape.step of separate cores,
   nothing else; and the ratio fused / bare (also against the back-to-back steps of (a) when run).

The frames fed in (c) and (d) are ones the ffnn stage accepts (the virtual actuator's rare
spikes, which ffnn refuses by design, are left out), so every missing armature is a real drop.
The skin stage is not in (c) and (d): its cost is measured in (a); the paper's 66 FPS is the
HoloLens render rate, which has no counterpart here (the skin step bounds the mesh rate).
"""

from __future__ import annotations

import os
import platform as _platform
import struct
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Callable

import numpy as np
from mcap.reader import make_reader

from softtwin import keys
from softtwin.bus.publisher import StreamPublisher
from softtwin.bus.session import BusConfig, open_session
from softtwin.msgs import ARMATURE_POSE, MARKER_SET, SENSOR_FRAME, SPLINE, SchemaRegistry, header
from softtwin.pipeline.fused import FusedChain
from softtwin.pipeline.model_setup import ensure_model
from softtwin.profiles import load_profile
from softtwin.sim.actuator import VirtualActuator
from softtwin.sim.dataset import make_calibration_dataset
from softtwin_bench.procs import StageProcs, child_env, endpoint, listen_ports

PAPER = {"network_ms": 0.68, "spline_bones_ms": 3.30, "holistic_ms": 2.69, "sensor_to_unity_ms": 5.18, "fps": 66.0}
TARGETS = {"network_us": 20.0, "spline_bones_us": 50.0, "in_process_p50_us": 100.0, "zenoh_p50_us": 1000.0,
           "zenoh_p99_us": 3000.0, "skin_100k_us": 1000.0}
PARTS = ("steps", "in_process", "zenoh", "robots", "fused")
_STAMP = struct.Struct("<iI")  # CDR: 4-byte encapsulation header, then Header.stamp (int32 sec, uint32 nanosec)


def _pcts(values_ns) -> dict:
    v = np.asarray(values_ns, dtype=np.float64) / 1e3
    if v.size == 0:
        return {"n": 0, "p50_us": float("nan"), "p99_us": float("nan"), "max_us": float("nan")}
    return {"n": int(v.size), "p50_us": float(np.percentile(v, 50)), "p99_us": float(np.percentile(v, 99)),
            "max_us": float(v.max()), "mean_us": float(v.mean())}


def stamp_ns_of(payload: bytes) -> int:
    """The header stamp of a CDR softtwin message, read straight from the bytes (every type starts with a Header)."""
    sec, nanosec = _STAMP.unpack_from(payload, 4)
    return sec * 1_000_000_000 + nanosec


# ---------------------------------------------------------------------------------------------- inputs
class _Inputs:
    """Realistic messages for every stage, and the model, prepared once."""

    def __init__(self, profile, model: Path, n: int, seed: int = 0) -> None:
        # lazy: pulls in onnxruntime, scipy
        from softtwin.model.ffnn_stage import FfnnCore
        from softtwin.shape.stage import ShapeCore
        from softtwin.sources.live import sensor_frame

        self.registry = reg = SchemaRegistry.default()
        self.ffnn = FfnnCore(profile, model_path=model)
        self.shape = ShapeCore(profile)
        act = VirtualActuator(profile, seed=seed)
        self.counts: list[np.ndarray] = []
        self.frames: list[dict] = []
        self.frame_bytes: list[bytes] = []
        self.markers: list[dict] = []
        self.armatures: list[dict] = []
        t = 1_760_000_000_000_000_000
        i = 0
        while len(self.frames) < n:
            if i > 20 * n + 100:
                raise RuntimeError(f"the model's markers are refused by the shape stage ({len(self.frames)} of {i} "
                                   f"frames usable): is {model} a model of this profile?")
            sample = act.step_auto(0.01, t_ns=t + i * 10_000_000)
            data = reg.encode(SENSOR_FRAME, sensor_frame(profile, sample.t_ns, i, sample.counts, "sim"))
            msg = reg.decode(SENSOR_FRAME, data)
            i += 1
            markers = self.ffnn.step(msg)
            if markers is None:  # a simulated spike: refused by ffnn by design, not fed to the benchmarks
                continue
            out = self.shape.step(markers)
            if out is None:
                continue
            self.counts.append(np.asarray(sample.counts, dtype=np.float64))
            self.frames.append(msg)
            self.frame_bytes.append(data)
            self.markers.append(markers)
            self.armatures.append(out["armature"])


def _per_call(fn, items: list, calls: int, warmup: int = 200) -> list[int]:
    for k in range(min(warmup, calls)):
        fn(items[k % len(items)])
    out = []
    clock = time.perf_counter_ns
    for k in range(calls):
        item = items[k % len(items)]
        t0 = clock()
        fn(item)
        out.append(clock() - t0)
    return out


def _per_call_after_idle(fn, items: list, calls: int, idle_s: float = 0.005) -> list[int]:
    """Each call after `idle_s` of sleep, as a stage at 200 Hz sees its samples: the CPU may have gone to
    a sleep state and other work may have taken the caches meanwhile."""
    out = []
    clock = time.perf_counter_ns
    for k in range(calls):
        time.sleep(idle_s)
        item = items[k % len(items)]
        t0 = clock()
        fn(item)
        out.append(clock() - t0)
    return out


def train_e2e_model(profile, path: Path, n: int, seed: int = 0) -> Path:
    """An end-to-end model (sensors -> bellow bends) trained on `n` virtual-actuator configurations."""
    # lazy: pulls in scipy
    from softtwin.model.calibrate import CalibrationConfig, calibrate, write_model

    result = calibrate(make_calibration_dataset(profile, n=n, seed=seed), CalibrationConfig(end_to_end=True, seed=seed,
                                                                                            restarts=1))
    return write_model(result, path)[0]


def _holistic(profile, inputs: _Inputs, calls: int, e2e_model: Path) -> dict:
    """The pose stage with the trained end-to-end model, its network call and its forward kinematics alone,
    and decode -> pose -> encode in one process."""
    # lazy: pulls in scipy
    from softtwin.model.calibrate import load_card
    from softtwin.model.pose_stage import PoseCore

    core = PoseCore(profile, model_path=e2e_model)
    counts = [core.accept(f) for f in inputs.frames]
    free = [core.free_parameters(core.runtime.run_one(x)) for x in counts]
    decode = inputs.registry.codec(SENSOR_FRAME).decode
    encode = inputs.registry.codec(ARMATURE_POSE).encode
    try:
        test = load_card(e2e_model).get("errors", {}).get("test", {})
    except (OSError, ValueError):
        test = {}
    return {"free_parameters": len(core.layout.free_names), "model_outputs": core.runtime.n_out,
            "model_test_rmse_rad": test.get("rmse_overall"),
            **_pcts(_per_call(core.step, inputs.frames, calls)),
            "network": _pcts(_per_call(core.runtime.run_one, counts, calls)),
            "forward_kinematics": _pcts(_per_call(core.shape.pose_from_free, free, calls)),
            "sensor_to_armature": _pcts(_per_call(lambda data: encode(core.step(decode(data))), inputs.frame_bytes,
                                                  calls))}


def _steps(profile, inputs: _Inputs, calls: int, skin_vertices: int, skin_calls: int, e2e_model: Path) -> dict:
    # lazy: pulls in scipy
    from softtwin.rigs import mesh_rig
    from softtwin.skin.stage import SkinConfig, SkinCore

    res = {"ffnn": _pcts(_per_call(inputs.ffnn.step, inputs.frames, calls)),
           "shape": _pcts(_per_call(inputs.shape.step, inputs.markers, calls)),
           "ffnn_after_idle": _pcts(_per_call_after_idle(inputs.ffnn.step, inputs.frames, min(calls, 400))),
           "shape_after_idle": _pcts(_per_call_after_idle(inputs.shape.step, inputs.markers, min(calls, 400)))}
    skin = SkinCore(profile, SkinConfig(skin_vertices, max_rate_hz=1e6), mesh_rig(profile, skin_vertices))
    arm = []
    for k, a in enumerate(inputs.armatures[:max(skin_calls, 1)]):  # increasing stamps: the rate limit never skips
        arm.append(dict(a, header={"stamp": {"sec": 1_800_000_000 + k, "nanosec": 0}, "frame_id": "base"}))
    res["skin"] = {"vertices": int(skin.rig.rest_positions_mm.shape[0]), "influences": 4,
                   **_pcts(_per_call(skin.step, arm, len(arm), warmup=min(10, len(arm))))}
    if skin.skipped:
        raise RuntimeError("skin benchmark frames were rate limited")
    res["holistic"] = _holistic(profile, inputs, calls, e2e_model)
    return res


def _in_process(inputs: _Inputs, calls: int) -> dict:
    reg, ffnn, shape = inputs.registry, inputs.ffnn, inputs.shape
    decode_frame = reg.codec(SENSOR_FRAME).decode
    enc_arm, enc_mk, enc_sp = reg.codec(ARMATURE_POSE).encode, reg.codec(MARKER_SET).encode, reg.codec(SPLINE).encode

    def to_armature(data: bytes) -> bytes:
        return enc_arm(shape.step(ffnn.step(decode_frame(data)))["armature"])

    def all_outputs(data: bytes) -> bytes:
        markers = ffnn.step(decode_frame(data))
        enc_mk(markers)
        out = shape.step(markers)
        enc_sp(out["spline"])
        return enc_arm(out["armature"])

    return {"sensor_to_armature": _pcts(_per_call(to_armature, inputs.frame_bytes, calls)),
            "sensor_to_armature_all_outputs": _pcts(_per_call(all_outputs, inputs.frame_bytes, calls)),
            "decode_sensor_frame": _pcts(_per_call(decode_frame, inputs.frame_bytes, calls)),
            "encode_armature": _pcts(_per_call(enc_arm, inputs.armatures, calls))}


# ---------------------------------------------------------------------------------------------- over Zenoh
class _Feeder:
    """This process's side: publishers of sensor frames, one subscriber of every robot's armature."""

    def __init__(self, session, robots: list[str], profile, registry) -> None:
        self.registry = registry
        self.profile = profile
        self.pubs = {r: StreamPublisher(session, keys.data_key(r, "sensors/raw"), SENSOR_FRAME, registry)
                     for r in robots}
        self.codec = registry.codec(SENSOR_FRAME)
        self.names = profile.sensors.channel_names
        self._lock = threading.Lock()
        self.received: dict[str, list[tuple[int, int]]] = {r: [] for r in robots}
        self._arm_keys = {keys.data_key(r, "armature"): r for r in robots}
        self._sub = session.declare_subscriber(f"{keys.ROOT}/*/armature", self._on_armature)
        self._last_stamp = 0

    def _on_armature(self, sample) -> None:
        t = time.time_ns()
        robot = self._arm_keys.get(str(sample.key_expr))
        if robot is None:
            return
        stamp = stamp_ns_of(sample.payload.to_bytes())
        with self._lock:
            self.received[robot].append((stamp, t))

    def send(self, robot: str, index: int, counts: np.ndarray) -> int:
        """Stamp (now, unique), encode, put: as a source does. Returns the stamp."""
        t = time.time_ns()
        if t <= self._last_stamp:
            t = self._last_stamp + 1
        self._last_stamp = t
        self.pubs[robot].put_encoded(self.codec.encode({
            "header": header(t, "base"), "source": "bench", "sample_index": index, "channel_names": self.names,
            "units": ["count"] * len(self.names), "values": counts}))
        return t

    def reset(self) -> None:
        with self._lock:
            for v in self.received.values():
                v.clear()

    def count(self, robot: str) -> int:
        with self._lock:
            return len(self.received[robot])

    def close(self) -> None:
        self._sub.undeclare()
        for p in self.pubs.values():
            p.close()


def _wait_ready(feeder: _Feeder, robots: list[str], counts: list[np.ndarray], procs: StageProcs,
                timeout_s: float) -> None:
    """Send warm-up frames until every robot's armature comes back, then a burst to warm the paths."""
    deadline = time.monotonic() + timeout_s
    pending = set(robots)
    k = 0
    while pending:
        if time.monotonic() > deadline:
            raise RuntimeError(f"no armature from the stage processes of {', '.join(sorted(pending))} "
                               f"within {timeout_s:.0f} s")
        procs.check_alive()
        for r in list(pending):
            feeder.send(r, k, counts[k % len(counts)])
        k += 1
        time.sleep(0.05)
        pending = {r for r in pending if feeder.count(r) == 0}
    for _ in range(100):
        for r in robots:
            feeder.send(r, k, counts[k % len(counts)])
        k += 1
        time.sleep(0.002)
    time.sleep(0.3)
    feeder.reset()


def _paced_run(feeder: _Feeder, robots: list[str], counts: list[np.ndarray], rate_hz: float, seconds: float,
               drain_s: float = 2.0) -> dict:
    """Each robot at `rate_hz`, staggered evenly; returns sent/received/drops and the latency percentiles."""
    n_per = max(1, int(round(rate_hz * seconds)))
    period = 1.0 / (rate_hz * len(robots))
    sent: dict[str, set[int]] = {r: set() for r in robots}
    lateness = []
    t0 = time.perf_counter()
    k = 0
    for i in range(n_per):
        for r in robots:
            due = t0 + k * period
            delay = due - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            else:
                lateness.append(-delay)
            sent[r].add(feeder.send(r, i, counts[(i * 7 + k) % len(counts)]))
            k += 1
    send_s = time.perf_counter() - t0
    total = sum(len(s) for s in sent.values())
    deadline = time.monotonic() + drain_s
    last, last_change = -1, time.monotonic()
    while time.monotonic() < deadline:
        got = sum(feeder.count(r) for r in robots)
        if got >= total:
            break
        if got != last:
            last, last_change = got, time.monotonic()
        elif time.monotonic() - last_change > 1.0:
            break
        time.sleep(0.02)
    with feeder._lock:
        received = {r: list(v) for r, v in feeder.received.items()}
    lat, per_robot = [], {}
    for r in robots:
        rows = [(s, t) for s, t in received[r] if s in sent[r]]
        got = {s for s, _ in rows}
        per_robot[r] = {"sent": len(sent[r]), "received": len(got), "dropped": len(sent[r] - got),
                        "duplicates": len(rows) - len(got)}
        lat.extend(t - s for s, t in rows)
    dropped = sum(v["dropped"] for v in per_robot.values())
    return {"robots": len(robots), "rate_hz_per_robot": rate_hz, "seconds": seconds,
            "achieved_send_rate_hz": total / send_s if send_s > 0 else 0.0,
            "sender_late_p99_us": float(np.percentile(lateness, 99) * 1e6) if lateness else 0.0,
            "sent": total, "received": total - dropped, "dropped": dropped,
            "latency": _pcts(lat), "per_robot": per_robot}


def _zenoh_run(profile, model: Path, counts: list[np.ndarray], robots: list[str], rate_hz: float,
               seconds: float, startup_timeout_s: float) -> dict:
    ports = listen_ports(1 + 2 * len(robots))
    p0 = ports[0]
    session = open_session(BusConfig(listen=(endpoint(p0),), multicast=False))
    procs = StageProcs()
    feeder = None
    try:
        feeder = _Feeder(session, robots, profile, SchemaRegistry.default())
        for k, r in enumerate(robots):
            p_ffnn, p_shape = ports[1 + 2 * k], ports[2 + 2 * k]
            procs.start(f"{r}/ffnn", ["ffnn", "--robot", r, "--profile", profile_arg(profile), "--model", str(model),
                                      "--no-multicast", "--listen", endpoint(p_ffnn), "--connect", endpoint(p0)])
            procs.start(f"{r}/shape", ["shape", "--robot", r, "--profile", profile_arg(profile), "--no-multicast",
                                       "--listen", endpoint(p_shape), "--connect", endpoint(p0),
                                       "--connect", endpoint(p_ffnn)])
        t_start = time.monotonic()
        _wait_ready(feeder, robots, counts, procs, startup_timeout_s)
        startup_s = time.monotonic() - t_start
        result = _paced_run(feeder, robots, counts, rate_hz, seconds)
        result["processes"] = len(procs.procs)
        result["startup_s"] = startup_s
    finally:
        if feeder is not None:
            feeder.close()
        summaries = procs.stop()
        session.close()
    result["stages"] = summaries
    return result


def _fused_run(profile, model: Path, inputs: _Inputs, rate_hz: float, seconds: float, startup_timeout_s: float,
               work: Path) -> dict:
    """(e): see the module docstring."""
    # lazy: loaded only when this runs
    import signal

    # lazy: loaded only when this runs
    import subprocess

    # lazy: pulls in scipy
    from softtwin.rigs import rig_for

    # lazy: pulls in scipy
    from softtwin.rigs.config import PipelineConfig

    reg = inputs.registry
    robot = f"bench{os.getpid() % 100_000}-fused"
    port = listen_ports(1)[0]
    rig = rig_for(profile)
    config = PipelineConfig(source="none", model_path=model, stages=("ffnn", "shape"))
    specs = rig.stage_specs(config)
    names = ("ffnn", "shape")
    bare = {n: rig.make_core(n, profile, config) for n in names}
    recording = work / "fused.mcap"
    session = open_session(BusConfig(listen=(endpoint(port),), multicast=False))
    chain = sensors = rec = None
    try:
        chain = FusedChain(session, robot, reg, {n: specs[n] for n in names},
                           {n: rig.make_core(n, profile, config) for n in names}, fed_streams=("sensors/raw",))
        sensors = StreamPublisher(session, keys.data_key(robot, "sensors/raw"), SENSOR_FRAME, reg)
        rec = subprocess.Popen([sys.executable, "-m", "softtwin", "record", "-o", str(recording), "--quiet",
                                "--no-multicast", "--connect", endpoint(port), keys.robot_keys(robot)],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=child_env())
        deadline = time.monotonic() + startup_timeout_s
        while not sensors.matched:
            if rec.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"the recorder did not subscribe within {startup_timeout_s:.0f} s: "
                                   f"{(rec.stderr.read() if rec.poll() is not None else '')[-400:]}")
            time.sleep(0.05)
        time.sleep(0.5)
        template = dict(inputs.frames[0])
        frames = inputs.frames

        def fused(k: int) -> None:
            frame = {**template, "header": header(time.time_ns(), "base"), "sample_index": k,
                     "values": frames[k % len(frames)]["values"]}
            chain.feed("sensors/raw", frame, lambda: sensors.put(frame))   # as a source does

        ffnn, shape = bare["ffnn"].step, bare["shape"].step
        clock = time.perf_counter_ns
        bare_ns: list[int] = []

        def bare_steps(k: int) -> None:
            frame = frames[k % len(frames)]
            t0 = clock()
            shape(ffnn(frame))
            bare_ns.append(clock() - t0)

        for k in range(200):  # warm-up, not counted
            fused(k)
            bare_steps(k)
            time.sleep(0.001)
        bare_ns.clear()
        chain.latency = type(chain.latency)()
        warm_sent = 200
        ticks = max(2, int(round(rate_hz * seconds)) * 2)  # fused and bare ticks alternate, each at rate_hz
        period = 1.0 / (2 * rate_hz)
        t0 = time.perf_counter()
        for k in range(ticks):
            delay = t0 + k * period - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            if k % 2 == 0:
                fused(warm_sent + k // 2)
            else:
                bare_steps(k // 2)
        sent = warm_sent + (ticks + 1) // 2
        lat = chain.latency
        steps = {st.spec.name: st.counters.run_summary() for st in chain.stages}
        time.sleep(1.0)
    finally:
        if chain is not None:
            chain.close()
        if sensors is not None:
            sensors.close()
        session.close()
        if rec is not None and rec.poll() is None:
            rec.send_signal(signal.SIGINT)
            try:
                rec.wait(timeout=30)
            except subprocess.TimeoutExpired:
                rec.kill()
                rec.wait()
    counts = _recorded_counts(recording)
    b = _pcts(bare_ns)
    fused_p50, fused_p99 = lat.percentile(50), lat.percentile(99)
    return {"rate_hz": rate_hz, "seconds": seconds, "frames": (ticks + 1) // 2,
            "sensor_to_armature": {"n": lat.n, "p50_us": fused_p50, "p99_us": fused_p99},
            "bare_steps_same_pace": b,
            "ratio_p50": fused_p50 / b["p50_us"] if b["n"] else float("nan"),
            "p99_over_p50": fused_p99 / fused_p50 if fused_p50 else float("nan"),
            "chain_steps": {n: {"p50_us": v["step_p50_us"], "p99_us": v["step_p99_us"], "out": v["out"]}
                            for n, v in steps.items()},
            "published": sent, "recorded": counts}


def _recorded_counts(path: Path) -> dict[str, int]:
    """Messages per stream (the key after the robot) in a recording, {} if there is none."""
    counts: dict[str, int] = {}
    if not path.exists():
        return counts
    with open(path, "rb") as f:
        for _schema, channel, _message in make_reader(f).iter_messages():
            stream = channel.topic.split("/", 2)[-1]
            counts[stream] = counts.get(stream, 0) + 1
    return counts


def profile_arg(profile) -> str:
    return str(profile.source_path) if profile.source_path and not getattr(profile, "builtin", False) else profile.name


def _guarded(fn, say) -> dict:
    """A Zenoh run that fails (a stage process that does not start, ...) is reported, not fatal."""
    try:
        return fn()
    except RuntimeError as exc:
        say(f"  failed: {exc}")
        return {"error": str(exc)}


# ---------------------------------------------------------------------------------------------- entry point
def run_pipeline_bench(model: Path | None = None, *, e2e_model: Path | None = None, profile: str = "bellows-finger",
                       calls: int = 2000,
                       skin_vertices: int = 100_000, skin_calls: int = 200, rate_hz: float = 1000.0,
                       seconds: float = 3.0, robots: int = 10, robots_rate_hz: float = 100.0,
                       robots_seconds: float = 3.0, train_samples: int = 300, startup_timeout_s: float = 90.0,
                       fused_rate_hz: float = 100.0, fused_seconds: float | None = None,
                       parts: tuple[str, ...] = PARTS,
                       say: Callable[[str], None] = lambda _m: None) -> dict:
    """All five measurements (or `parts` of them) in one run; see the module docstring."""
    prof = load_profile(profile)
    unknown = set(parts) - set(PARTS)
    if unknown:
        raise ValueError(f"unknown bench part(s): {', '.join(sorted(unknown))}")
    with tempfile.TemporaryDirectory(prefix="softtwin-bench-") as tmp:
        work = Path(tmp)
        if model is None:
            say(f"training a model on {train_samples} virtual-actuator samples (once, into {work}) ...")
            model, _ = ensure_model(prof, work / "bench.onnx", n=train_samples, say=lambda _m: None)
        model = Path(model)
        if "steps" in parts and e2e_model is None:
            say(f"training an end-to-end model on {train_samples} virtual-actuator samples (once, into {work}) ...")
            e2e_model = train_e2e_model(prof, work / "bench-e2e.onnx", train_samples)
        say("preparing frames ...")
        inputs = _Inputs(prof, model, n=max(calls, skin_calls, 500))
        result: dict = {"machine": {"cpus": os.cpu_count(), "python": _platform.python_version(),
                                    "platform": _platform.platform()},
                        "profile": prof.name, "model": str(model), "paper": dict(PAPER), "targets": dict(TARGETS)}
        if "steps" in parts:
            say(f"(a) stage steps: {calls} calls each, skin at {skin_vertices} vertices ...")
            result["steps"] = _steps(prof, inputs, calls, skin_vertices, skin_calls, Path(e2e_model))
        if "in_process" in parts:
            say("(b) sensor -> armature in one process ...")
            result["in_process"] = _in_process(inputs, calls)
        pid = os.getpid() % 100_000
        if "zenoh" in parts:
            say(f"(c) one process per stage over Zenoh: 1 robot at {rate_hz:g} Hz for {seconds:g} s ...")
            result["zenoh"] = _guarded(lambda: _zenoh_run(prof, model, inputs.counts, [f"bench{pid}-solo"],
                                                          rate_hz, seconds, startup_timeout_s), say)
        if "robots" in parts:
            say(f"(d) {robots} robots at {robots_rate_hz:g} Hz each for {robots_seconds:g} s "
                f"({2 * robots} stage processes) ...")
            names = [f"bench{pid}-r{k:02d}" for k in range(robots)]
            result["robots"] = _guarded(lambda: _zenoh_run(prof, model, inputs.counts, names, robots_rate_hz,
                                                           robots_seconds, startup_timeout_s), say)
        if "fused" in parts:
            fs = seconds if fused_seconds is None else fused_seconds
            say(f"(e) the fused chain (softtwin run's), recorded by another process: {fused_rate_hz:g} Hz for "
                f"{fs:g} s, alternating with the bare core steps at the same pace ...")
            result["fused"] = _guarded(lambda: _fused_run(prof, model, inputs, fused_rate_hz, fs, startup_timeout_s,
                                                          work), say)
            st = result.get("steps")
            f = result["fused"]
            if st and "error" not in f:
                b2b = st["ffnn"]["p50_us"] + st["shape"]["p50_us"]
                f["bare_steps_back_to_back_p50_us"] = b2b
                f["ratio_p50_back_to_back"] = f["sensor_to_armature"]["p50_us"] / b2b
        result["model"] = str(model) if Path(model).parent != work else "trained for the run (temporary)"
        if e2e_model is not None:
            result["e2e_model"] = (str(e2e_model) if Path(e2e_model).parent != work
                                   else f"trained for the run on {train_samples} virtual samples (temporary)")
    return result


def _us(v: float) -> str:
    if v != v:
        return "-"
    return f"{v / 1e3:.2f} ms" if v >= 1000 else f"{v:.1f} us"


def format_pipeline_bench(r: dict) -> str:
    """The table: ours beside the paper's, with the targets."""
    paper = r["paper"]
    rows: list[tuple[str, str, str, str]] = []
    s = r.get("steps")
    if s:
        rows.append(("network (ffnn step)", f"{paper['network_ms']:.2f} ms",
                     f"{_us(s['ffnn']['p50_us'])} / {_us(s['ffnn']['p99_us'])}", "< 20 us"))
        rows.append(("spline + bones (shape step)", f"{paper['spline_bones_ms']:.2f} ms",
                     f"{_us(s['shape']['p50_us'])} / {_us(s['shape']['p99_us'])}", "< 50 us"))
        if "ffnn_after_idle" in s:
            rows.append(("  ffnn / shape step after a 5 ms idle gap (cold CPU)", "-",
                         f"{_us(s['ffnn_after_idle']['p50_us'])} / {_us(s['shape_after_idle']['p50_us'])} (p50)", ""))
        h = s["holistic"]
        rows.append((f"holistic (pose step: trained 16-10-{h['model_outputs']} + FK to "
                     f"{h['free_parameters']} bones)", f"{paper['holistic_ms']:.2f} ms",
                     f"{_us(h['p50_us'])} / {_us(h['p99_us'])}", ""))
        rows.append(("  of which network / forward kinematics", "-",
                     f"{_us(h['network']['p50_us'])} / {_us(h['forward_kinematics']['p50_us'])} (p50)", ""))
        rows.append(("  sensor -> armature through it, one process", "-",
                     f"{_us(h['sensor_to_armature']['p50_us'])} / {_us(h['sensor_to_armature']['p99_us'])}", ""))
        k = s["skin"]
        rows.append((f"skin step ({k['vertices'] // 1000} k vertices x 4)", "-",
                     f"{_us(k['p50_us'])} / {_us(k['p99_us'])}", "< 1 ms"))
    ip = r.get("in_process")
    if ip:
        a, b = ip["sensor_to_armature"], ip["sensor_to_armature_all_outputs"]
        rows.append(("sensor -> armature, one process (decode..encode)", "-",
                     f"{_us(a['p50_us'])} / {_us(a['p99_us'])}", "p50 < 100 us"))
        rows.append(("  same, markers + spline encoded too", "-", f"{_us(b['p50_us'])} / {_us(b['p99_us'])}", ""))
        d, e = ip["decode_sensor_frame"], ip["encode_armature"]
        rows.append(("  of which decode SensorFrame / encode ArmaturePose", "-",
                     f"{_us(d['p50_us'])} / {_us(e['p50_us'])} (p50)", ""))
    z = r.get("zenoh")
    failed = [(label, part["error"]) for label, part in (("zenoh", z), ("robots", r.get("robots")),
                                                         ("fused", r.get("fused")))
              if part and "error" in part]
    if z and "error" in z:
        z = None
    if z:
        lat = z["latency"]
        rows.append((f"sensor -> armature, process per stage, Zenoh, {z['rate_hz_per_robot']:g} Hz",
                     f"{paper['sensor_to_unity_ms']:.2f} ms (to Unity)",
                     f"{_us(lat['p50_us'])} / {_us(lat['p99_us'])}", "p50 < 1 ms, p99 < 3 ms"))
        rows.append((f"  drops at {z['rate_hz_per_robot']:g} Hz (sent -> received)", "-",
                     f"{z['dropped']} ({z['sent']} -> {z['received']})", "0"))
    m = r.get("robots")
    if m and "error" not in m:
        lat = m["latency"]
        rows.append((f"{m['robots']} robots x {m['rate_hz_per_robot']:g} Hz, {m['processes']} stage processes", "-",
                     f"{_us(lat['p50_us'])} / {_us(lat['p99_us'])}, {m['dropped']} dropped of {m['sent']}",
                     "0 drops"))
    f = r.get("fused")
    if f and "error" not in f:
        lat, b = f["sensor_to_armature"], f["bare_steps_same_pace"]
        rows.append((f"sensor -> armature published, fused chain (softtwin run), {f['rate_hz']:g} Hz, recorded", "-",
                     f"{_us(lat['p50_us'])} / {_us(lat['p99_us'])} (p99/p50 {f['p99_over_p50']:.1f})",
                     "p50 <= 1.5x bare, p99 <= 3x p50"))
        rows.append(("  bare ffnn + shape steps, same run, same pace", "-",
                     f"{_us(b['p50_us'])} / {_us(b['p99_us'])}; fused/bare p50 {f['ratio_p50']:.2f}x", ""))
        if "bare_steps_back_to_back_p50_us" in f:
            rows.append(("  bare ffnn + shape steps back to back (a)", "-",
                         f"{_us(f['bare_steps_back_to_back_p50_us'])} (p50); fused/bare "
                         f"{f['ratio_p50_back_to_back']:.2f}x", ""))
        cs = f["chain_steps"]
        rows.append(("  ffnn / shape step inside the chain", "-",
                     " / ".join(_us(cs[n]["p50_us"]) for n in ("ffnn", "shape")) + " (p50)", ""))
        rec = f["recorded"]
        rows.append(("  recorded by another process: sensors/raw, markers, spline, armature", "-",
                     ", ".join(str(rec.get(k, 0)) for k in ("sensors/raw", "markers", "spline", "armature"))
                     + f" of {f['published']} published", ""))
    if s:
        rows.append(("frame rate", f"{paper['fps']:.0f} FPS (HoloLens render)",
                     f"skin step bound {1e6 / s['skin']['p50_us']:.0f} FPS at {s['skin']['vertices'] // 1000} k"
                     + (f"; {z['rate_hz_per_robot']:g} Hz sensor rate with {z['dropped']} drops" if z else ""), ""))
    w = [max(len(x[i]) for x in rows + [("measure", "paper", "ours (p50 / p99)", "target")]) for i in range(4)]
    head = ("measure", "paper", "ours (p50 / p99)", "target")
    lines = [f"softtwin bench pipeline ({r['machine']['cpus']} CPUs, Python {r['machine']['python']}; "
             f"model: {r['model']}" + (f"; end-to-end model: {r['e2e_model']}" if r.get("e2e_model") else "") + ")",
             "",
             "  ".join(h.ljust(w[i]) for i, h in enumerate(head)), "  ".join("-" * n for n in w)]
    lines += ["  ".join(c.ljust(w[i]) for i, c in enumerate(row)) for row in rows]
    for label in ("zenoh", "robots"):
        part = r.get(label)
        if part and "error" not in part:
            st = part.get("stages", {})
            steps = ", ".join(f"{k} step p50 {v.get('step_p50_us', 0):.0f} us" for k, v in list(st.items())[:2])
            lines.append(f"{label}: send rate achieved {part['achieved_send_rate_hz']:.0f} Hz, startup "
                         f"{part['startup_s']:.1f} s; {steps}")
    lines += [f"{label}: FAILED: {error}" for label, error in failed]
    return "\n".join(lines)
