"""One hop over Zenoh, measured: what `softtwin bench router` and `softtwin bench security` share.

A publisher and a subscriber session in this process (one clock, so one-way latency is exact):
latency of small tagged samples at a fixed rate, then throughput of 64 B samples sent flat out
with BLOCK congestion control (nothing may be lost, so the figure is what gets through, not what
was sent). The benches differ in how the two sessions meet (peer to peer, a plain router, TLS and
access control).
"""

from __future__ import annotations

import struct
import subprocess
import sys
import threading
import time
from dataclasses import dataclass

import numpy as np
import zenoh

from softtwin.errors import ConfigError


@dataclass(frozen=True)
class HopConfig:
    seconds: float = 3.0
    rate_hz: float = 1000.0
    payload_bytes: int = 256

    def __post_init__(self) -> None:
        if self.seconds <= 0 or self.rate_hz <= 0:
            raise ConfigError("--seconds and --rate must be > 0")
        if self.payload_bytes < 9:
            raise ConfigError("payloads carry a tag and an 8-byte send time: --payload must be >= 9")

    def as_dict(self) -> dict:
        return {"seconds": self.seconds, "rate_hz": self.rate_hz, "payload_bytes": self.payload_bytes}


def start_router(*flags: str) -> subprocess.Popen:
    """`softtwin router FLAGS --quiet` in its own process, once it has printed its two start lines."""
    proc = subprocess.Popen([sys.executable, "-m", "softtwin", "router", *flags, "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    for _ in range(2):
        if not proc.stdout.readline():
            raise RuntimeError(f"softtwin router did not start: {proc.stderr.read().strip()}")
    return proc


def measure_hop(pub_session: zenoh.Session, sub_session: zenoh.Session, key: str, cfg: HopConfig,
                match_timeout_s: float) -> dict:
    """Latency at cfg.rate_hz, then throughput flat out, from `pub_session` to `sub_session` on `key`."""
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
    deadline = time.monotonic() + match_timeout_s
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


def format_hop(name: str, result: dict, width: int) -> str:
    """One row: latency p50/p99 and throughput of one case."""
    lat, thr = result["latency"], result["throughput"]
    p50 = "n/a" if lat["p50_us"] is None else f"{lat['p50_us']:.0f}"
    p99 = "n/a" if lat["p99_us"] is None else f"{lat['p99_us']:.0f}"
    return (f"  {name:<{width}} latency p50 {p50} us p99 {p99} us ({lat['received']}/{lat['sent']}) | "
            f"throughput {thr['msg_per_s']:.0f} msg/s ({thr['received']}/{thr['sent']})")


def hop_ratios(result: dict, bare: dict) -> dict:
    """`result` against the bare hop of the same run: latency p50/p99 as multiples of the bare one's,
    throughput as a fraction of it (None where a side has no figure)."""
    def div(a, b):
        return None if a is None or b in (None, 0) else a / b
    lat, blat = result["latency"], bare["latency"]
    return {"latency_p50": div(lat["p50_us"], blat["p50_us"]), "latency_p99": div(lat["p99_us"], blat["p99_us"]),
            "throughput": div(result["throughput"]["msg_per_s"], bare["throughput"]["msg_per_s"])}


def format_ratios(name: str, ratios: dict, bare_name: str, width: int) -> str:
    """One row: the ratios of `hop_ratios` against `bare_name`."""
    def fmt(v, unit):
        return "n/a" if v is None else f"{v:.2f}{unit}"
    return (f"  {name:<{width}} vs {bare_name}: latency p50 {fmt(ratios['latency_p50'], 'x')}, p99 "
            f"{fmt(ratios['latency_p99'], 'x')} | throughput {fmt(ratios['throughput'], 'x')}")
