"""The floor of the soak: the same traffic through the bare libraries, in the soak's process layout.

One publisher process puts every robot's streams with the payloads a `softtwin run` publishes (taken
once from a real pipeline: sensors/raw, the truth, markers, spline, armature at the robot rate, the mesh
at its rate) from one thread on a sleep-until schedule: no simulator, no stages, no encoding. One
recorder process writes every sample with mcap's `Writer`, log time at receipt; one relay process
publishes every armature to mosquitto with paho (QoS 0), as the gateway does; the bench counts what
arrives. `softtwin bench soak` runs it after its own run and prints ours / bare: what softtwin's own
work costs over what the libraries need to move the same messages on this machine now.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

from softtwin_bench.procs import BenchError, child_env, endpoint, listen_ports, ratio_or_none, subscribed_client

ROLES = ("publisher", "recorder", "relay")
MQTT_TOPIC = "bare/{robot}/armature"


def soak_payloads(profile_name: str, model: Path, mesh_vertices: int, seconds_s: float = 0.3) -> dict[str, bytes]:
    """Stream name -> the payload a `softtwin run` of this profile publishes on it (ticked for `seconds_s`
    on a local session, the last sample of each key kept)."""
    # lazy: the product's pipeline only where the payloads are made
    import zenoh

    from softtwin.bus.session import BusConfig, open_session
    from softtwin.msgs import SchemaRegistry
    from softtwin.pipeline.runner import Pipeline
    from softtwin.profiles import load_profile
    from softtwin.rigs.config import PipelineConfig

    profile = load_profile(profile_name)
    got: dict[str, bytes] = {}
    prefix = "softtwin/bare-payloads/"
    with open_session(BusConfig(multicast=False)) as session:
        sub = session.declare_subscriber(prefix + "**", zenoh.handlers.Callback(
            lambda s: got.__setitem__(str(s.key_expr)[len(prefix):], s.payload.to_bytes())))
        cfg = PipelineConfig(source="sim", model_path=Path(model), mesh_vertices=mesh_vertices, mesh_rate_hz=10.0,
                             camera_fps=0.0, stages=("ffnn", "shape", "skin"))
        pipe = Pipeline(session, profile, "bare-payloads", SchemaRegistry.default(), cfg)
        try:
            end = time.monotonic() + seconds_s
            i = 0
            while time.monotonic() < end or "mesh" not in got:
                pipe.source._tick(i)
                i += 1
                time.sleep(0.01)
                if i > 1000:
                    raise BenchError("the pipeline published no mesh in 1000 ticks")
        finally:
            pipe.close()
            sub.undeclare()
    # the data streams a run publishes per tick (and the mesh); not its diagnostics, nor the latched topology
    return {name: data for name, data in got.items() if not name.startswith("diag/") and name != "mesh/topology"}


# -- the processes -------------------------------------------------------------------------------------
def _session(listen: str, connect: list[str]):
    from softtwin.bus.session import BusConfig, open_session

    return open_session(BusConfig(listen=(listen,), connect=tuple(connect), multicast=False))


def _publisher(args) -> dict:
    """Every robot's streams at `rate_hz` from one thread (robots staggered over the period), the mesh at
    `mesh_rate_hz`; congestion control BLOCK, as softtwin publishes."""
    import zenoh

    payloads = {k: bytes.fromhex(v) for k, v in json.loads(Path(args.payloads).read_text()).items()}
    robots = args.robots.split(",")
    session = _session(args.listen, args.connect)
    every = {name: (max(1, round(args.rate_hz / args.mesh_rate_hz)) if name == "mesh" else 1) for name in payloads}
    pubs = [[(session.declare_publisher(f"softtwin/{r}/{name}", congestion_control=zenoh.CongestionControl.BLOCK),
              payloads[name], every[name]) for name in payloads] for r in robots]
    time.sleep(args.settle_s)
    period = 1.0 / args.rate_hz
    n = len(robots)
    ticks = [0] * n
    t0 = time.perf_counter()
    cpu0 = time.process_time()
    end = t0 + args.seconds
    k = 0
    while True:
        robot, i = k % n, k // n
        due = t0 + i * period + robot * period / n
        if due >= end:
            break
        delay = due - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        for pub, data, each in pubs[robot]:
            if i % each == 0:
                pub.put(data)
        ticks[robot] += 1
        k += 1
    wall = time.perf_counter() - t0
    cpu = time.process_time() - cpu0
    time.sleep(0.5)
    return {"role": "publisher", "rate_hz": [t / wall for t in ticks], "cpu_s": cpu, "wall_s": wall}


def _subscribe_until_stdin_closes(args, key_expr: str, on_sample) -> float:
    """Subscribe, say "ready", serve until the bench closes our stdin; the CPU seconds it took meanwhile."""
    session = _session(args.listen, args.connect)
    sub = session.declare_subscriber(key_expr, on_sample)
    cpu0 = time.process_time()
    print("ready", flush=True)
    sys.stdin.read()
    sub.undeclare()
    return time.process_time() - cpu0


def _recorder(args) -> dict:
    """Every sample into one MCAP file with mcap's Writer, a channel per key, log time at receipt."""
    from mcap.writer import Writer

    lock = threading.Lock()
    stream = open(args.output, "wb")
    writer = Writer(stream)
    writer.start()
    channels: dict[str, int] = {}
    count = [0]

    def on_sample(sample) -> None:
        t = time.time_ns()
        key = str(sample.key_expr)
        data = sample.payload.to_bytes()
        with lock:
            cid = channels.get(key)
            if cid is None:
                cid = channels[key] = writer.register_channel(key, "cdr", 0)
            writer.add_message(cid, log_time=t, data=data, publish_time=t)
            count[0] += 1

    cpu_s = _subscribe_until_stdin_closes(args, "softtwin/**", on_sample)
    with lock:
        writer.finish()
        stream.close()
    return {"role": "recorder", "written": count[0], "cpu_s": cpu_s}


def _relay(args) -> dict:
    """Every armature to the broker, QoS 0, published from the Zenoh callback (as the gateway does)."""
    import paho.mqtt.client as mqtt

    client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=f"bare-soak-{os.getpid()}")
    client.connect("127.0.0.1", args.broker_port, keepalive=30)
    client.loop_start()
    sent = [0]

    def on_sample(sample) -> None:
        robot = str(sample.key_expr).split("/")[1]
        client.publish(MQTT_TOPIC.format(robot=robot), sample.payload.to_bytes(), qos=0)
        sent[0] += 1

    cpu_s = _subscribe_until_stdin_closes(args, "softtwin/*/armature", on_sample)
    client.loop_stop()
    return {"role": "relay", "sent": sent[0], "cpu_s": cpu_s}


# -- the bench side ------------------------------------------------------------------------------------
class _Counter:
    """Armatures arriving over MQTT, counted per robot (no parse)."""

    def __init__(self, port: int) -> None:
        self.counts: dict[str, int] = {}
        self._lock = threading.Lock()
        self._client = subscribed_client(port, [(MQTT_TOPIC.format(robot="+"), 0)], self._on_message,
                                         f"bare-soak-count-{os.getpid()}", "the bare soak's MQTT counter")

    def _on_message(self, _c, _u, msg) -> None:
        robot = msg.topic.split("/")[1]
        with self._lock:
            self.counts[robot] = self.counts.get(robot, 0) + 1

    def close(self) -> None:
        self._client.loop_stop()
        self._client.disconnect()


def _start(role: str, extra: list[str]) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "softtwin_bench.bare_soak", role, *extra], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=child_env())


def _ready(proc: subprocess.Popen, role: str, timeout_s: float = 60.0) -> None:
    line = [""]
    reader = threading.Thread(target=lambda: line.__setitem__(0, proc.stdout.readline()), daemon=True)
    reader.start()
    reader.join(timeout_s)
    if line[0].strip() != "ready":
        proc.kill()
        raise BenchError(f"the bare soak's {role} did not start: {line[0].strip()!r} {proc.stderr.read()[-400:]}")


def _result(proc: subprocess.Popen, role: str, timeout_s: float) -> dict:
    """Its stdin closed (the recorder and the relay stop on it), its last stdout line as JSON."""
    out, err = proc.communicate(input="", timeout=timeout_s)
    try:
        return json.loads(out.strip().splitlines()[-1])
    except (ValueError, IndexError):
        raise BenchError(f"the bare soak's {role} gave no result (exit {proc.returncode}): {err[-400:]}") from None


def run_bare_soak(robots: list[str], rate_hz: float, seconds: float, payloads: dict[str, bytes], broker_port: int,
                  work: Path, mesh_rate_hz: float = 10.0) -> dict:
    """The bare processes on `broker_port` (a running mosquitto) for `seconds`; rates, counts and cores."""
    ports = listen_ports(3)
    rec_ep, relay_ep, pub_ep = (endpoint(p) for p in ports)
    payload_file = work / "bare-payloads.json"
    payload_file.write_text(json.dumps({k: v.hex() for k, v in payloads.items()}))
    procs: dict[str, subprocess.Popen] = {}
    counter = None
    try:
        procs["recorder"] = _start("recorder", [rec_ep, str(work / "bare.mcap")])
        _ready(procs["recorder"], "recorder")
        procs["relay"] = _start("relay", [relay_ep, str(broker_port)])
        _ready(procs["relay"], "relay")
        counter = _Counter(broker_port)
        procs["publisher"] = _start("publisher", [pub_ep, str(payload_file), ",".join(robots), f"{rate_hz:g}",
                                                  f"{mesh_rate_hz:g}", f"{seconds:g}", rec_ep, relay_ep])
        results = {"publisher": _result(procs["publisher"], "publisher", seconds + 120.0)}
        time.sleep(1.0)
        for role in ("recorder", "relay"):
            results[role] = _result(procs[role], role, 60.0)
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
        if counter is not None:
            counter.close()
    pub = results["publisher"]
    rates = sorted(pub["rate_hz"])
    return {"seconds": seconds, "robots": len(robots), "streams": sorted(payloads),
            "payload_bytes": {k: len(v) for k, v in payloads.items()},
            "source_rate_hz": {"median": rates[len(rates) // 2], "min": rates[0]},
            "recorded": results["recorder"]["written"], "relayed": results["relay"]["sent"],
            "mqtt_received": sum(counter.counts.values()) if counter is not None else 0,
            "cores": {role: results[role]["cpu_s"] / pub["wall_s"] for role in ROLES}}


def bare_ratios(ours_cores: dict[str, float], ours_rate_hz: float, bare: dict) -> dict:
    """Ours / bare: cores of each role (run vs publisher, recorder vs recorder, gateway vs relay) and the
    source rate (below 1: ours falls behind where the libraries keep up)."""
    pairs = {"run": "publisher", "recorder": "recorder", "gateway": "relay"}
    out = {ours: ratio_or_none(ours_cores.get(ours), bare["cores"].get(theirs)) for ours, theirs in pairs.items()}
    out["source_rate"] = ratio_or_none(ours_rate_hz, bare["source_rate_hz"]["median"])
    return out


def _main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="python -m softtwin_bench.bare_soak")
    sub = p.add_subparsers(dest="role", required=True)
    pub = sub.add_parser("publisher")
    for name in ("listen", "payloads", "robots"):
        pub.add_argument(name)
    pub.add_argument("rate_hz", type=float)
    pub.add_argument("mesh_rate_hz", type=float)
    pub.add_argument("seconds", type=float)
    pub.add_argument("connect", nargs="+")
    pub.add_argument("--settle-s", dest="settle_s", type=float, default=1.0)
    rec = sub.add_parser("recorder")
    rec.add_argument("listen")
    rec.add_argument("output")
    rec.set_defaults(connect=[])
    rel = sub.add_parser("relay")
    rel.add_argument("listen")
    rel.add_argument("broker_port", type=int)
    rel.set_defaults(connect=[])
    args = p.parse_args(argv)
    result = {"publisher": _publisher, "recorder": _recorder, "relay": _relay}[args.role](args)
    print(json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))
