"""Processes the benchmarks start and stop by their pids: stage subprocesses, mosquitto, the gateway,
an MQTT subscriber in the bench's own process, and loopback endpoints for them.

Shared by `softtwin bench pipeline|gateway|view|soak`, so that each starts them the same way.
"""

from __future__ import annotations

import json
import os
import random
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import paho.mqtt.client as mqtt

from softtwin.bus.ports import free_port
from softtwin.errors import SofttwinError

MOSQUITTO = "/usr/sbin/mosquitto"


class BenchError(SofttwinError, RuntimeError):
    """The benchmark cannot run here (no mosquitto, a process that does not start)."""


def child_env() -> dict:
    """One BLAS thread per child: 20 processes on 2 cores each spinning a thread pool measure the pool."""
    return dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")


class Broker:
    """An anonymous mosquitto on a free loopback port, started and stopped (by its pid) here."""

    def __init__(self, folder: Path, mosquitto: str = MOSQUITTO) -> None:
        if not Path(mosquitto).exists():
            raise BenchError(f"no mosquitto at {mosquitto} (Debian: apt-get install mosquitto)")

        self.mosquitto = mosquitto
        self.port = free_port()
        self.config = folder / "mosquitto.conf"
        lines = ["persistence false", "log_dest none", "allow_anonymous true", f"listener {self.port} 127.0.0.1",
                 "max_queued_messages 1000", "set_tcp_nodelay true"]
        if os.geteuid() == 0:
            lines.insert(0, "user root")
        self.config.write_text("\n".join(lines) + "\n")
        self.proc: subprocess.Popen | None = None

    def start(self, timeout_s: float = 10.0) -> None:
        self.proc = subprocess.Popen([self.mosquitto, "-c", str(self.config)], stdout=subprocess.DEVNULL,
                                     stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", self.port)) == 0:
                    return
            time.sleep(0.01)
        self.kill()
        raise BenchError(f"mosquitto did not listen on {self.port}")

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=10)
        self.proc = None


_STAMP = re.compile(rb'"stamp":\{"secs":(\d+),"nsecs":(\d+)\}')
LATENCY_BIN_NS = 50_000
LATENCY_BINS = 4000  # 50 us bins up to 200 ms; the last bin holds everything later


def armature_stamp_ns(payload: bytes) -> int | None:
    """The header stamp of the gateway's armature JSON without parsing it: a regex over the head only
    (the stamp comes second in the header), ~25 x cheaper than json.loads of a 1.7 kB pose.
    None when the head does not look like that, so that a caller can fall back to the full parse."""
    m = _STAMP.search(payload, 0, 128)
    return int(m[1]) * 1_000_000_000 + int(m[2]) if m is not None else None


def ratio_or_none(ours: float | None, bare: float | None) -> float | None:
    """Ours / bare, the benches' ratio to the bare library; None where a side has no figure (None, NaN, or a
    bare figure that is not positive)."""
    if ours is None or ours != ours or bare is None or not bare > 0:
        return None
    return ours / bare


def latency_percentiles_ms(hist: list[int], pcts: tuple[float, ...] = (50.0, 99.0)) -> dict[str, float]:
    """Percentiles of a latency histogram of `LATENCY_BIN_NS` bins (bin centres), NaN when it is empty."""
    total = sum(hist)
    out: dict[str, float] = {}
    for q in pcts:
        if total == 0:
            out[f"p{q:g}_ms"] = float("nan")
            continue
        rank, seen = q / 100.0 * total, 0
        for k, n in enumerate(hist):
            seen += n
            if seen >= rank and n:
                out[f"p{q:g}_ms"] = (k + 0.5) * LATENCY_BIN_NS / 1e6
                break
    return out


def subscribed_client(port: int, topics, on_message, client_id: str, what: str, configure=None) -> mqtt.Client:
    """A paho client on the loopback broker at `port`, its network loop running and `topics` subscribed
    (the broker's SUBACK seen) before it returns; `configure(client)` runs before the connect. BenchError
    naming `what` when the subscription is not there within 10 s."""
    subscribed = threading.Event()
    client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=client_id)
    client.on_connect = lambda c, _u, _f, rc, _p: None if rc.is_failure else c.subscribe(topics)
    client.on_subscribe = lambda *_a: subscribed.set()
    client.on_message = on_message
    if configure is not None:
        configure(client)
    client.connect_async("127.0.0.1", port, keepalive=10)
    client.loop_start()
    if not subscribed.wait(10):
        client.disconnect()
        client.loop_stop()
        raise BenchError(f"{what} did not subscribe")
    return client


class Subscriber:
    """The armature poses and the status messages of every robot, in this process.

    `counting=False`: paho, (robot, stamp_ns, receipt_ns) of every pose, each JSON fully parsed (the
    gateway bench's latencies per sample; paho reconnects after a broker restart). `counting=True`
    (the soak, 1000 poses/s competing for the cores): per robot a count and a fixed-size histogram of
    stamp -> receipt latency (memory flat over a long run); the stamp by `armature_stamp_ns`, the full
    parse only for a pose whose head does not match, a pose that does not parse at all counted in
    `unparsed`, lost connections in `error`. Counting without json.loads takes paho's cost at
    1000 poses/s from 5.6-8.1 % to 5.4-5.8 % of a core."""

    TOPICS = [("softtwin/+/armature", 0), ("softtwin/+/status", 1)]

    def __init__(self, port: int, counting: bool = False) -> None:
        self.counting = counting
        self.rows: list[tuple[str, int, int]] = []
        self.counts: dict[str, int] = {}
        self.latency_hist = [0] * LATENCY_BINS
        self.slow_parsed = 0
        self.unparsed = 0
        self.status: list[tuple[str, str, int]] = []
        self._topics: dict[str, tuple[str, bool]] = {}
        self._lock = threading.Lock()
        self._closing = False
        self.disconnects = 0

        def configure(client: mqtt.Client) -> None:
            client.reconnect_delay_set(0.02, 0.05)
            client.on_disconnect = self._on_disconnect

        self._client = subscribed_client(port, self.TOPICS, self._on_count_message if counting else self._on_message,
                                         f"bench-{os.getpid()}", "the bench's MQTT subscriber", configure)

    def _on_disconnect(self, *_a) -> None:
        if not self._closing:
            with self._lock:
                self.disconnects += 1

    @property
    def error(self) -> str | None:
        """The connection losses of the subscriber, if any (paho reconnects; what the broker dropped
        meanwhile shows as MQTT lost)."""
        return f"{self.disconnects} connection losses" if self.disconnects else None

    def _on_message(self, _c, _u, msg) -> None:
        t = time.time_ns()
        robot = msg.topic.split("/")[1]
        doc = json.loads(msg.payload)
        with self._lock:
            if msg.topic.endswith("/armature"):
                st = doc["header"]["stamp"]
                self.rows.append((robot, st["secs"] * 1_000_000_000 + st["nsecs"], t))
            else:
                self.status.append((robot, doc["state"], t))

    def _on_count_message(self, _c, _u, msg) -> None:
        t = time.time_ns()
        topic, payload = msg.topic, msg.payload
        hit = self._topics.get(topic)
        if hit is None:  # (robot, is an armature), cached: a soak has a few dozen topics
            hit = self._topics[topic] = (topic.split("/")[1], topic.endswith("/armature"))
        robot, armature = hit
        if not armature:
            try:
                state = json.loads(payload)["state"]
            except (ValueError, KeyError, TypeError):
                return
            with self._lock:
                self.status.append((robot, state, t))
            return
        stamp = armature_stamp_ns(payload)
        slow = stamp is None
        if slow:
            try:
                st = json.loads(payload)["header"]["stamp"]
                stamp = int(st["secs"]) * 1_000_000_000 + int(st["nsecs"])
            except (ValueError, KeyError, TypeError):
                stamp = None
        with self._lock:
            self.counts[robot] = self.counts.get(robot, 0) + 1
            if stamp is None:
                self.unparsed += 1
                return
            self.slow_parsed += slow
            self.latency_hist[min(LATENCY_BINS - 1, max(0, (t - stamp) // LATENCY_BIN_NS))] += 1

    def count(self) -> int:
        with self._lock:
            return sum(self.counts.values()) if self.counting else len(self.rows)

    def take(self) -> list[tuple[str, int, int]]:
        with self._lock:
            rows, self.rows = self.rows, []
        return rows

    def take_counts(self) -> dict[str, int]:
        """Poses per robot since the last call (counting mode)."""
        with self._lock:
            counts, self.counts = self.counts, {}
        return counts

    def online_since(self, robot: str, t_ns: int) -> int | None:
        with self._lock:
            hits = [t for r, s, t in self.status if r == robot and s == "online" and t >= t_ns]
        return hits[0] if hits else None

    def close(self) -> None:
        self._closing = True
        self._client.disconnect()
        self._client.loop_stop()


class Gateway:
    def __init__(self, broker_port: int, listen: str, connects: list[str], robots: tuple[str, ...] = ()) -> None:
        cmd = [sys.executable, "-m", "softtwin", "gateway", "--broker", f"mqtt://127.0.0.1:{broker_port}",
               "--max-rate", "0", "--rig-vertices", "2000", "--no-multicast", "--listen", listen]
        for c in connects:
            cmd += ["--connect", c]
        for r in robots:
            cmd += ["--robot", r]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=child_env())

    def check_alive(self) -> None:
        if self.proc.poll() is not None:
            raise BenchError(f"the gateway exited with {self.proc.returncode}: {self.proc.stderr.read()[-400:]}")

    def rss_kib(self) -> int:
        for line in Path(f"/proc/{self.proc.pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
        return 0

    def cpu_s(self) -> float:
        fields = Path(f"/proc/{self.proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    def stop(self) -> dict:
        interrupt(self.proc)
        doc, _err = collect_summary(self.proc, 20)
        return doc if doc is not None else {"error": f"exit {self.proc.returncode}, no summary"}


def interrupt(proc: subprocess.Popen) -> None:
    """SIGINT to a softtwin command still running: it finalizes and prints its JSON summary."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)


def collect_summary(proc: subprocess.Popen, timeout_s: float) -> tuple[object | None, str]:
    """Wait for the process (killed past `timeout_s`); its last stdout line as JSON (None when there is
    none, or it is not JSON) and its stderr."""
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
    try:
        return json.loads((out or "").strip().splitlines()[-1]), err or ""
    except (ValueError, IndexError):
        return None, err or ""


class StageProcs:
    """`softtwin stage` subprocesses, started and stopped by this object only (by their pids)."""

    def __init__(self) -> None:
        self.procs: list[tuple[str, subprocess.Popen]] = []

    def start(self, label: str, args: list[str]) -> None:
        p = subprocess.Popen([sys.executable, "-m", "softtwin", "stage", *args], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, env=child_env())
        self.procs.append((label, p))

    def check_alive(self) -> None:
        for label, p in self.procs:
            if p.poll() is not None:
                err = p.stderr.read() if p.stderr else ""
                raise RuntimeError(f"stage process {label} exited with {p.returncode}: {err.strip()[-400:]}")

    def stop(self, whole: bool = False) -> dict[str, dict]:
        """SIGINT (the stages finalize and print their counters), then collect; kill what hangs.

        Per process its stage's summary; `whole`: the process's whole summary line (`softtwin run`
        prints one entry per stage and one for the source)."""
        for _label, p in self.procs:
            interrupt(p)
        summaries: dict[str, dict] = {}
        for label, p in self.procs:
            doc, _err = collect_summary(p, 15)
            try:
                summaries[label] = dict(doc) if whole else next(iter(doc.values()))
            except (ValueError, StopIteration, AttributeError, TypeError):
                summaries[label] = {"error": f"exit {p.returncode}, no summary"}
        self.procs.clear()
        return summaries


def endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def listen_ports(n: int) -> list[int]:
    """`n` free loopback ports below the kernel's ephemeral range, so that no outgoing connection (of the
    stage processes' own sessions) can take one between the check here and the process binding it."""
    try:
        low = int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        low = 32768
    rng = random.Random()
    ports: list[int] = []
    while len(ports) < n:
        port = rng.randrange(max(1024, low - 12_000), low)
        if port in ports:
            continue
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
            try:
                sock.bind(("127.0.0.1", port))
            except OSError:
                continue
        ports.append(port)
    return ports
