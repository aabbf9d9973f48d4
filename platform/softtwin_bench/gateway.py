"""`softtwin bench gateway`: sensor stamp -> MQTT subscriber latency, throughput and memory of the gateway.

Everything on loopback, each stage its own process, a mosquitto started here (anonymous, free port):

a. **latency**: SensorFrames from this process (stamp = send time, as a source does) -> `softtwin stage
   ffnn` -> `softtwin stage shape` -> `softtwin gateway` -> mosquitto -> a paho subscriber in this
   process; latency = receipt - the pose's header stamp (the sensor sample's), p50/p99, beside the
   sensor -> armature latency over Zenoh of the same samples (the gateway's and the broker's share is
   the difference). The gateway runs with `--max-rate 0`, so no pose is held by the rate limit. Then the
   floor of the same path in the same run: the same hops as processes that only forward bytes and one
   paho QoS 0 publish (`softtwin_bench.bare_chain`), and the ratio.
b. **throughput**: `robots` robots at `rate_hz` each, real ArmaturePose messages published from this
   process straight to the gateway (no stage processes: 20 of them would measure the 2 cores, not the
   gateway) -> broker -> subscriber; sent/received, latency, and the gateway's RSS sampled every
   `rss_period_s` (growth = last sample against the one after the first 10 % of the run).
c. **reconnect**: the broker killed and restarted on the same port: time from its return until the
   gateway's retained status is back online (3 times).
"""

from __future__ import annotations

import os
import platform as _platform
import shutil
import tempfile
import threading
import time
from pathlib import Path
from typing import Callable

import numpy as np

from softtwin import keys
from softtwin.bus.publisher import StreamPublisher
from softtwin.bus.session import BusConfig, open_session
from softtwin.msgs import ARMATURE_POSE, SENSOR_FRAME, SchemaRegistry, header
from softtwin.pipeline.model_setup import ensure_model
from softtwin.profiles import load_profile
from softtwin_bench.bare_chain import bare_chain_latency
from softtwin_bench.pipeline import _Inputs, profile_arg, stamp_ns_of
from softtwin_bench.procs import MOSQUITTO, BenchError, Broker, Gateway, StageProcs, Subscriber, endpoint, listen_ports

PAPER = {"sensor_to_unity_ms": 5.18, "structure_and_send_mqtt_ms": 1.19}
TARGETS = {"p50_ms": 1.5, "p99_ms": 3.0, "rss_growth_pct": 5.0, "p50_over_bare": 1.5}
SENSOR_FRAME_BYTES = 572
"""A bellows-finger SensorFrame's CDR size: the bare chain forwards payloads of it."""
def _pcts_ms(values_ns) -> dict:
    v = np.asarray(values_ns, dtype=np.float64) / 1e6
    if v.size == 0:
        return {"n": 0, "p50_ms": float("nan"), "p99_ms": float("nan"), "max_ms": float("nan")}
    return {"n": int(v.size), "p50_ms": float(np.percentile(v, 50)), "p99_ms": float(np.percentile(v, 99)),
            "max_ms": float(v.max())}


def _wait(pred: Callable[[], bool], timeout_s: float, what: str, alive: Callable[[], None]) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        alive()
        if time.monotonic() > deadline:
            raise BenchError(f"{what} within {timeout_s:.0f} s")
        time.sleep(0.05)


class _Sensors:
    """SensorFrame publisher of one robot: stamps unique and increasing, taken before encoding."""

    def __init__(self, session, robot: str, profile, registry) -> None:
        self.pub = StreamPublisher(session, keys.data_key(robot, "sensors/raw"), SENSOR_FRAME, registry)
        self.codec = registry.codec(SENSOR_FRAME)
        self.names = profile.sensors.channel_names
        self._last = 0

    def send(self, index: int, counts: np.ndarray) -> int:
        t = max(time.time_ns(), self._last + 1)
        self._last = t
        self.pub.put_encoded(self.codec.encode({
            "header": header(t, "base"), "source": "bench", "sample_index": index, "channel_names": self.names,
            "units": ["count"] * len(self.names), "values": counts}))
        return t


def _latency_run(prof, model: Path, counts: list[np.ndarray], broker: Broker, rate_hz: float, seconds: float,
                 startup_timeout_s: float) -> dict:
    robot = f"gwbench{os.getpid() % 100_000}"
    ep = [endpoint(p) for p in listen_ports(4)]
    session = open_session(BusConfig(listen=(ep[0],), multicast=False))
    procs = StageProcs()
    gw = sub = None
    arm: list[tuple[int, int]] = []
    lock = threading.Lock()

    def on_arm(sample) -> None:
        t = time.time_ns()
        with lock:
            arm.append((stamp_ns_of(sample.payload.to_bytes()), t))

    zsub = session.declare_subscriber(keys.data_key(robot, "armature"), on_arm)
    try:
        sensors = _Sensors(session, robot, prof, SchemaRegistry.default())
        procs.start("ffnn", ["ffnn", "--robot", robot, "--profile", profile_arg(prof), "--model", str(model),
                             "--no-multicast", "--listen", ep[1], "--connect", ep[0]])
        procs.start("shape", ["shape", "--robot", robot, "--profile", profile_arg(prof), "--no-multicast",
                              "--listen", ep[2], "--connect", ep[0], "--connect", ep[1]])
        gw = Gateway(broker.port, ep[3], ep[:3], robots=(robot,))
        sub = Subscriber(broker.port)

        def alive() -> None:
            procs.check_alive()
            gw.check_alive()

        t0 = time.monotonic()
        k = 0
        deadline = t0 + startup_timeout_s
        while sub.count() == 0:
            alive()
            if time.monotonic() > deadline:
                raise BenchError(f"no pose over MQTT within {startup_timeout_s:.0f} s")
            sensors.send(k, counts[k % len(counts)])
            k += 1
            time.sleep(0.05)
        startup_s = time.monotonic() - t0
        for _ in range(200):
            sensors.send(k, counts[k % len(counts)])
            k += 1
            time.sleep(0.003)
        time.sleep(0.5)
        sub.take()
        with lock:
            arm.clear()
        sent: set[int] = set()
        period = 1.0 / rate_hz
        n = max(1, int(rate_hz * seconds))
        t_start = time.perf_counter()
        for i in range(n):
            delay = t_start + i * period - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            sent.add(sensors.send(k + i, counts[(k + i) % len(counts)]))
        time.sleep(1.5)  # drain
        rows = [(s, t) for _r, s, t in sub.take() if s in sent]
        with lock:
            arm_rows = [(s, t) for s, t in arm if s in sent]
    finally:
        zsub.undeclare()
        if sub is not None:
            sub.close()
        gw_summary = gw.stop() if gw is not None else {}
        stages = procs.stop()
        session.close()
    got = {s for s, _ in rows}
    return {"robot_rate_hz": rate_hz, "seconds": seconds, "sent": len(sent), "received": len(got),
            "dropped": len(sent - got), "startup_s": startup_s,
            "sensor_to_mqtt": _pcts_ms([t - s for s, t in rows]),
            "sensor_to_armature_zenoh": _pcts_ms([t - s for s, t in arm_rows]),
            "gateway_step_p50_us": gw_summary.get("robots", {}).get(robot, {}).get("step_p50_us", float("nan")),
            "gateway_step_p99_us": gw_summary.get("robots", {}).get(robot, {}).get("step_p99_us", float("nan")),
            "stages": {k: {"step_p50_us": v.get("step_p50_us")} for k, v in stages.items()}}


def _latency_rounds(prof, model: Path, counts: list[np.ndarray], broker: Broker, rate_hz: float, seconds: float,
                    startup_timeout_s: float, rounds: int, say: Callable[[str], None]) -> dict:
    """Ours and the bare chain in `rounds` pairs, the order swapped every round (a load spike lands on
    either side as often): the round with the median p50 ratio is reported in full, with every round's
    figures and the median ratios beside it."""
    pairs: list[dict] = []
    for k in range(rounds):
        order = ("ours", "bare") if k % 2 == 0 else ("bare", "ours")
        pair: dict = {}
        for which in order:
            if which == "ours":
                say(f"(a) round {k + 1}/{rounds}: sensor -> ffnn -> shape -> gateway -> mosquitto -> paho, "
                    f"{rate_hz:g} Hz for {seconds:g} s ...")
                pair["ours"] = _latency_run(prof, model, counts, broker, rate_hz, seconds, startup_timeout_s)
            else:
                say(f"    round {k + 1}/{rounds}: the bare chain on the same broker (3 Zenoh relay processes "
                    f"forwarding bytes, one paho QoS 0 publish), {rate_hz:g} Hz for {seconds:g} s ...")
                pair["bare"] = _bare_run(broker, rate_hz, seconds)
        ours, bare = pair["ours"]["sensor_to_mqtt"], pair["bare"]
        pair["ratio_p50"] = ours["p50_ms"] / bare["p50_ms"]
        pair["ratio_p99"] = ours["p99_ms"] / bare["p99_ms"]
        pairs.append(pair)
    by_ratio = sorted(pairs, key=lambda p: p["ratio_p50"])
    middle = by_ratio[len(by_ratio) // 2]
    lat = dict(middle["ours"])
    lat["bare_chain"] = middle["bare"]
    lat["ratio_p50"] = float(np.median([p["ratio_p50"] for p in pairs]))
    lat["ratio_p99"] = float(np.median([p["ratio_p99"] for p in pairs]))
    lat["rounds"] = [{"first": "ours" if k % 2 == 0 else "bare", "ours_p50_ms": p["ours"]["sensor_to_mqtt"]["p50_ms"],
                      "ours_p99_ms": p["ours"]["sensor_to_mqtt"]["p99_ms"], "bare_p50_ms": p["bare"]["p50_ms"],
                      "bare_p99_ms": p["bare"]["p99_ms"], "ratio_p50": p["ratio_p50"], "ratio_p99": p["ratio_p99"]}
                     for k, p in enumerate(pairs)]
    return lat


def _bare_run(broker: Broker, rate_hz: float, seconds: float) -> dict:
    """The floor of (a): the same hops, each process only forwarding bytes (`softtwin_bench.bare_chain`)."""
    ep = [endpoint(p) for p in listen_ports(4)]
    session = open_session(BusConfig(listen=(ep[0],), multicast=False))
    try:
        return bare_chain_latency(session, broker.port, ep, rate_hz, seconds, SENSOR_FRAME_BYTES, _pcts_ms)
    finally:
        session.close()


def _throughput_run(prof, armatures: list[dict], broker: Broker, robots: int, rate_hz: float, minutes: float,
                    rss_period_s: float, reconnects: int, say: Callable[[str], None]) -> dict:
    names = [f"gwtp{os.getpid() % 100_000}-r{k:02d}" for k in range(robots)]
    ep = [endpoint(p) for p in listen_ports(2)]
    session = open_session(BusConfig(listen=(ep[0],), multicast=False))
    reg = SchemaRegistry.default()
    codec = reg.codec(ARMATURE_POSE)
    pubs = {r: StreamPublisher(session, keys.data_key(r, "armature"), ARMATURE_POSE, reg) for r in names}
    gw = Gateway(broker.port, ep[1], [ep[0]])
    sub = None
    last = [0]

    def send(robot: str, i: int) -> int:
        t = max(time.time_ns(), last[0] + 1)
        last[0] = t
        pubs[robot].put_encoded(codec.encode(dict(armatures[i % len(armatures)], header=header(t, "base"))))
        return t

    samples: list[dict] = []
    latencies: list[np.ndarray] = []
    received = sent = 0
    reconnect_s: list[float] = []
    try:
        sub = Subscriber(broker.port)
        deadline = time.monotonic() + 60
        k = 0
        while {r for r, _s, _t in sub.rows} != set(names):  # a robot's first pose opens its MQTT connection
            gw.check_alive()
            if time.monotonic() > deadline:
                raise BenchError("not every robot reached MQTT within 60 s")
            for r in names:
                send(r, k)
            k += 1
            time.sleep(0.05)
        time.sleep(0.5)
        sub.take()
        period = 1.0 / (rate_hz * robots)
        total_s = minutes * 60.0
        t0 = time.perf_counter()
        next_sample = t0
        cpu0 = gw.cpu_s()
        j = 0
        while True:
            now = time.perf_counter()
            if now >= next_sample:
                rows = sub.take()
                received += len(rows)
                latencies.append(np.fromiter((t - s for _r, s, t in rows), dtype=np.int64, count=len(rows)))
                samples.append({"t_s": now - t0, "rss_kib": gw.rss_kib(), "cpu_s": gw.cpu_s() - cpu0,
                                "sent": sent, "received": received})
                next_sample += rss_period_s
                if len(samples) % max(1, int(60 / rss_period_s)) == 0:
                    say(f"  {now - t0:.0f} s: RSS {samples[-1]['rss_kib'] / 1024:.1f} MiB, {received} of {sent} "
                        f"received")
            if now - t0 >= total_s:
                break
            due = t0 + j * period
            if due > now:
                time.sleep(min(due - now, max(0.0, next_sample - now)))
                continue
            send(names[j % robots], j // robots)
            sent += 1
            j += 1
        send_s = time.perf_counter() - t0
        time.sleep(1.5)
        rows = sub.take()
        received += len(rows)
        latencies.append(np.fromiter((t - s for _r, s, t in rows), dtype=np.int64, count=len(rows)))
        samples.append({"t_s": time.perf_counter() - t0, "rss_kib": gw.rss_kib(), "cpu_s": gw.cpu_s() - cpu0,
                        "sent": sent, "received": received})
        for _ in range(reconnects):
            broker.kill()
            time.sleep(1.0)
            broker.start()
            t_up = time.time_ns()
            _wait(lambda: sub.online_since(names[0], t_up) is not None, 30, "the gateway not back online",
                  gw.check_alive)
            reconnect_s.append((sub.online_since(names[0], t_up) - t_up) / 1e9)
    finally:
        if sub is not None:
            sub.close()
        summary = gw.stop()
        for p in pubs.values():
            p.close()
        session.close()
    base = samples[min(len(samples) - 1, max(1, len(samples) // 10))]["rss_kib"]
    lat = np.concatenate(latencies) if latencies else np.zeros(0)
    per = summary.get("robots", {})
    return {"robots": robots, "rate_hz_per_robot": rate_hz, "minutes": minutes, "sent": sent,
            "received": received, "lost": sent - received, "send_rate_hz": sent / send_s if send_s else 0.0,
            "armature_to_mqtt": _pcts_ms(lat),
            "rss_start_mib": base / 1024, "rss_end_mib": samples[-1]["rss_kib"] / 1024,
            "rss_max_mib": max(s["rss_kib"] for s in samples) / 1024,
            "rss_growth_pct": 100.0 * (samples[-1]["rss_kib"] - base) / base if base else float("nan"),
            "gateway_cpu_pct": 100.0 * samples[-1]["cpu_s"] / max(samples[-1]["t_s"], 1e-9),
            "gateway_sent": sum(v.get("sent", 0) for v in per.values()),
            "gateway_step_p50_us": float(np.median([v.get("step_p50_us", 0) for v in per.values()])) if per else 0.0,
            "reconnect_s": reconnect_s, "rss_samples": samples}


def run_gateway_bench(model: Path | None = None, *, profile: str = "bellows-finger", rate_hz: float = 200.0,
                      seconds: float = 5.0, robots: int = 10, robot_rate_hz: float = 100.0, minutes: float = 1.0,
                      rss_period_s: float = 5.0, reconnects: int = 3, train_samples: int = 300,
                      startup_timeout_s: float = 90.0, parts: tuple[str, ...] = ("latency", "throughput"),
                      rounds: int = 3,
                      mosquitto: str = MOSQUITTO, say: Callable[[str], None] = lambda _m: None) -> dict:
    """The measurements of the module docstring (reconnect runs at the end of the throughput run)."""
    if rounds < 1:
        raise ValueError(f"rounds must be at least 1, got {rounds}")
    unknown = set(parts) - {"latency", "throughput"}
    if unknown:
        raise ValueError(f"unknown bench part(s): {', '.join(sorted(unknown))}")
    if shutil.which("mosquitto") is None and not Path(mosquitto).exists():
        raise BenchError(f"no mosquitto at {mosquitto} (Debian: apt-get install mosquitto)")
    prof = load_profile(profile)
    with tempfile.TemporaryDirectory(prefix="softtwin-bench-gw-") as tmp:
        work = Path(tmp)
        if model is None:
            say(f"training a model on {train_samples} virtual-actuator samples (once, into {work}) ...")
            model, _ = ensure_model(prof, work / "bench.onnx", n=train_samples, say=lambda _m: None)
        say("preparing frames ...")
        inputs = _Inputs(prof, Path(model), n=500)
        broker = Broker(work, mosquitto)
        broker.start()
        result: dict = {"machine": {"cpus": os.cpu_count(), "python": _platform.python_version(),
                                    "load_avg_1min_at_start": os.getloadavg()[0]},
                        "paper": dict(PAPER), "targets": dict(TARGETS)}
        try:
            if "latency" in parts:
                result["latency"] = _latency_rounds(prof, Path(model), inputs.counts, broker, rate_hz, seconds,
                                                    startup_timeout_s, rounds, say)
            if "throughput" in parts:
                say(f"(b) {robots} robots x {robot_rate_hz:g} Hz through the gateway for {minutes:g} min, RSS every "
                    f"{rss_period_s:g} s; then (c) {reconnects} broker restarts ...")
                result["throughput"] = _throughput_run(prof, inputs.armatures, broker, robots, robot_rate_hz,
                                                       minutes, rss_period_s, reconnects, say)
        finally:
            broker.kill()
    result["machine"]["load_avg_1min_at_end"] = os.getloadavg()[0]
    return result


def format_gateway_bench(r: dict) -> str:
    mach = r["machine"]
    lines = [f"softtwin bench gateway ({mach['cpus']} CPUs, Python {mach['python']}; load average "
             f"{mach['load_avg_1min_at_start']:.1f} at start, {mach.get('load_avg_1min_at_end', float('nan')):.1f} "
             f"at end)"]
    a = r.get("latency")
    if a:
        m, z = a["sensor_to_mqtt"], a["sensor_to_armature_zenoh"]
        lines += [f"(a) sensor -> MQTT subscriber, stages in separate processes, {a['robot_rate_hz']:g} Hz, "
                  f"{a['received']} of {a['sent']} received:",
                  f"    p50 {m['p50_ms']:.2f} ms, p99 {m['p99_ms']:.2f} ms, max {m['max_ms']:.2f} ms "
                  f"(targets p50 < {TARGETS['p50_ms']} ms, p99 < {TARGETS['p99_ms']} ms; paper "
                  f"{PAPER['sensor_to_unity_ms']} ms to Unity)",
                  f"    of which sensor -> armature over Zenoh p50 {z['p50_ms']:.2f} ms, p99 {z['p99_ms']:.2f} ms; "
                  f"gateway + broker share p50 {m['p50_ms'] - z['p50_ms']:.2f} ms (paper "
                  f"{PAPER['structure_and_send_mqtt_ms']} ms); gateway step p50 {a['gateway_step_p50_us']:.0f} us, "
                  f"p99 {a['gateway_step_p99_us']:.0f} us"]
        bare = a.get("bare_chain")
        if bare:
            lines.append(f"    bare chain, same hops and broker, same run (3 Zenoh relays forwarding bytes, one paho "
                         f"QoS 0 publish; {bare['received']} of {bare['sent']}): p50 {bare['p50_ms']:.2f} ms, p99 "
                         f"{bare['p99_ms']:.2f} ms; ours/bare p50 {a['ratio_p50']:.2f}x, p99 {a['ratio_p99']:.2f}x "
                         f"(target p50 <= {TARGETS['p50_over_bare']}x)")
        rows = a.get("rounds") or []
        if len(rows) > 1:
            lines.append(f"    {len(rows)} rounds, the order swapped each round (the median one above; ratios are "
                         "medians): " + "; ".join(
                             f"{k + 1} ({row['first']} first) ours {row['ours_p50_ms']:.2f} / bare "
                             f"{row['bare_p50_ms']:.2f} ms = {row['ratio_p50']:.2f}x" for k, row in enumerate(rows)))
    b = r.get("throughput")
    if b:
        m = b["armature_to_mqtt"]
        lines += [f"(b) {b['robots']} robots x {b['rate_hz_per_robot']:g} Hz for {b['minutes']:g} min: sent "
                  f"{b['sent']} ({b['send_rate_hz']:.0f}/s), received {b['received']}, lost {b['lost']}; "
                  f"armature -> MQTT p50 {m['p50_ms']:.2f} ms, p99 {m['p99_ms']:.2f} ms",
                  f"    gateway RSS {b['rss_start_mib']:.1f} -> {b['rss_end_mib']:.1f} MiB "
                  f"(max {b['rss_max_mib']:.1f}), "
                  f"growth {b['rss_growth_pct']:+.1f} %; CPU {b['gateway_cpu_pct']:.0f} % of one core, step p50 "
                  f"{b['gateway_step_p50_us']:.0f} us"]
        if b["reconnect_s"]:
            lines.append("(c) broker restarted on the same port: gateway back online after "
                         + ", ".join(f"{x * 1e3:.0f}" for x in b["reconnect_s"]) + " ms")
    return "\n".join(lines)
