"""`softtwin bench security`: what TLS, user/password and access control cost through a router.

Two client sessions in this process (one clock, so one-way latency is exact) meet through a
`softtwin router` in its own process, three ways: plain `tcp/`, `tls/` (test CA), and `tls/` with
user/password and the softtwin access-control policy (the robot identity publishing
`sensors/raw`, the recorder identity subscribing to `softtwin/**`). Latency of small samples at a
fixed rate, then throughput of 64 B samples flat out with BLOCK (nothing may be lost).
"""

from __future__ import annotations

import secrets
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zenoh

from softtwin import keys
from softtwin.bus.certs import make_ca, make_leaf
from softtwin.bus.ports import free_port
from softtwin.bus.security import (
    NodeSecurity,
    TlsFiles,
    node_config,
    write_config,
    write_dictionary,
)
from softtwin.bus.session import BusConfig, open_session
from softtwin.errors import ConfigError
from softtwin.pipeline.policy import softtwin_policy

CASES = ("tcp", "tls", "tls+auth+acl")


@dataclass(frozen=True)
class SecurityBenchConfig:
    seconds: float = 3.0
    rate_hz: float = 1000.0
    payload_bytes: int = 256

    def __post_init__(self) -> None:
        if self.seconds <= 0 or self.rate_hz <= 0:
            raise ConfigError("--seconds and --rate must be > 0")
        if self.payload_bytes < 9:
            raise ConfigError("payloads carry a tag and an 8-byte send time: --payload must be >= 9")


def _files(folder: Path, case: str) -> tuple[Path, Path, Path]:
    """(router, publisher, subscriber) config files of one case."""
    endpoint = f"{'tcp' if case == 'tcp' else 'tls'}/127.0.0.1:{free_port()}"
    tls = users = None
    if case != "tcp":
        ca = make_ca(folder / "certs")
        server = make_leaf(ca, folder / "certs", "router", server=True)
        tls = (TlsFiles(ca.certificate, server.certificate, server.private_key), TlsFiles(ca.certificate))
    creds = {"robot": secrets.token_urlsafe(12), "recorder": secrets.token_urlsafe(12)}
    if case == "tls+auth+acl":
        users = write_dictionary(folder / "users.txt", creds)
    router = node_config(NodeSecurity("router", listen=(endpoint,), tls=tls[0] if tls else None,
                                      dictionary_file=users, policy=softtwin_policy() if users else None))
    out = [write_config(folder / f"{case}-router.json5".replace("+", "-"), router)]
    for role in ("robot", "recorder"):
        user = role if users else None
        conf = node_config(NodeSecurity("client", connect=(endpoint,), tls=tls[1] if tls else None, user=user,
                                        password=creds[role] if user else None))
        out.append(write_config(folder / f"{case}-{role}.json5".replace("+", "-"), conf))
    return out[0], out[1], out[2]


def _start_router(config: Path) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-m", "softtwin", "router", "--zenoh-config", str(config), "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    for _ in range(2):
        if not proc.stdout.readline():
            raise RuntimeError(f"softtwin router did not start: {proc.stderr.read().strip()}")
    return proc


def _session(path: Path) -> zenoh.Session:
    return open_session(BusConfig(mode=None, multicast=None, multicast_interface=None, zenoh_config=path))


def _measure(pub_session: zenoh.Session, sub_session: zenoh.Session, cfg: SecurityBenchConfig) -> dict:
    key = keys.data_key("b1", "sensors/raw")
    latencies: list[int] = []
    count = [0]
    done = threading.Event()

    def on_sample(sample) -> None:
        raw = sample.payload.to_bytes()
        if raw[:1] == b"L":
            latencies.append(time.perf_counter_ns() - struct.unpack_from("<q", raw, 1)[0])
            return
        count[0] += 1
        if raw[:1] == b"E":
            done.set()

    sub = sub_session.declare_subscriber(key, on_sample)
    pub = pub_session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
    deadline = time.monotonic() + 30
    while not pub.matching_status.matching:
        if time.monotonic() > deadline:
            raise RuntimeError("the subscriber was never matched")
        time.sleep(0.01)
    time.sleep(0.2)
    pad = bytes(cfg.payload_bytes - 9)
    period = 1.0 / cfg.rate_hz
    n = int(cfg.seconds * cfg.rate_hz)
    t0 = time.perf_counter()
    for i in range(n):
        while time.perf_counter() < t0 + i * period:
            time.sleep(min(period / 4, 0.0005))
        pub.put(b"L" + struct.pack("<q", time.perf_counter_ns()) + pad)
    time.sleep(0.5)
    small = b"T" + bytes(63)
    t0 = time.perf_counter()
    sent = 0
    while time.perf_counter() - t0 < cfg.seconds:
        for _ in range(100):
            pub.put(small)
        sent += 100
    pub.put(b"E")
    done.wait(30)
    took = time.perf_counter() - t0
    sub.undeclare()
    pub.undeclare()
    lat_us = np.asarray(latencies, dtype=np.float64) / 1e3
    return {"latency": {"sent": n, "received": len(latencies),
                        "p50_us": float(np.percentile(lat_us, 50)) if lat_us.size else None,
                        "p99_us": float(np.percentile(lat_us, 99)) if lat_us.size else None},
            "throughput": {"sent": sent + 1, "received": count[0], "msg_per_s": count[0] / took}}


def run_security_bench(cfg: SecurityBenchConfig) -> dict:
    results: dict = {"config": {"seconds": cfg.seconds, "rate_hz": cfg.rate_hz, "payload_bytes": cfg.payload_bytes}}
    with tempfile.TemporaryDirectory(prefix="softtwin-bench-security-") as tmp:
        for case in CASES:
            folder = Path(tmp) / case.replace("+", "-")
            folder.mkdir()
            router_file, pub_file, sub_file = _files(folder, case)
            router = _start_router(router_file)
            sessions = []
            try:
                sessions = [_session(pub_file), _session(sub_file)]
                results[case] = _measure(sessions[0], sessions[1], cfg)
            finally:
                for s in sessions:
                    s.close()
                router.send_signal(signal.SIGTERM)
                router.communicate(timeout=30)
    return results


def format_security_bench(r: dict) -> str:
    c = r["config"]
    lines = [(f"through softtwin router, {c['payload_bytes']} B at {c['rate_hz']:.0f} Hz for {c['seconds']} s, "
              "then 64 B flat out (BLOCK):")]
    for name in CASES:
        lat, thr = r[name]["latency"], r[name]["throughput"]
        p50 = "n/a" if lat["p50_us"] is None else f"{lat['p50_us']:.0f}"
        p99 = "n/a" if lat["p99_us"] is None else f"{lat['p99_us']:.0f}"
        lines.append(f"  {name:<13} latency p50 {p50} us p99 {p99} us ({lat['received']}/{lat['sent']}) | "
                     f"throughput {thr['msg_per_s']:.0f} msg/s ({thr['received']}/{thr['sent']})")
    return "\n".join(lines)
