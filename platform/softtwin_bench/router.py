"""`softtwin bench router`: what the hop through a `softtwin router` costs.

A publisher and a subscriber session in this process (one clock, so one-way
latency is exact) meet either directly (peer to peer) or as clients of a
`softtwin router` in its own process: latency of 256 B samples at a fixed rate,
then throughput of 64 B samples sent flat out with BLOCK congestion control
(nothing may be lost, so the figure is what gets through, not what was sent).
"""

from __future__ import annotations

import signal
import struct
import subprocess
import sys
import threading
import time
from dataclasses import dataclass

import numpy as np
import zenoh

from softtwin.bus.ports import free_port
from softtwin.bus.session import BusConfig, open_session
from softtwin.errors import ConfigError

_KEY = "softtwin/@bench/router"


@dataclass(frozen=True)
class RouterBenchConfig:
    seconds: float = 3.0
    rate_hz: float = 1000.0
    payload_bytes: int = 256

    def __post_init__(self) -> None:
        if self.seconds <= 0 or self.rate_hz <= 0:
            raise ConfigError("--seconds and --rate must be > 0")
        if self.payload_bytes < 9:
            raise ConfigError("payloads carry a tag and an 8-byte send time: --payload must be >= 9")


def _start_router(port: int) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-m", "softtwin", "router", "--listen", f"tcp/127.0.0.1:{port}",
                             "--no-multicast", "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    for _ in range(2):
        line = proc.stdout.readline()
        if not line:
            raise RuntimeError(f"softtwin router did not start: {proc.stderr.read().strip()}")
    return proc


def _pair(via_router: int | None) -> tuple[zenoh.Session, zenoh.Session]:
    if via_router is not None:
        ep = f"tcp/127.0.0.1:{via_router}"
        bus = BusConfig(mode="client", connect=(ep,), multicast=False)
        return open_session(bus), open_session(bus)
    ep = f"tcp/127.0.0.1:{free_port()}"
    return (open_session(BusConfig(listen=(ep,), multicast=False)),
            open_session(BusConfig(connect=(ep,), listen=(), multicast=False)))


def _wait_matching(pub, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not pub.matching_status.matching:
        if time.monotonic() > deadline:
            raise RuntimeError("the subscriber was never matched")
        time.sleep(0.01)
    time.sleep(0.2)


def _case(via_router: int | None, cfg: RouterBenchConfig) -> dict:
    a, b = _pair(via_router)
    try:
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

        sub = b.declare_subscriber(_KEY, on_sample)
        pub = a.declare_publisher(_KEY, congestion_control=zenoh.CongestionControl.BLOCK)
        _wait_matching(pub)
        pad = bytes(cfg.payload_bytes - 9)
        period = 1.0 / cfg.rate_hz
        n = int(cfg.seconds * cfg.rate_hz)
        t0 = time.perf_counter()
        for i in range(n):
            while time.perf_counter() < t0 + i * period:
                time.sleep(min(period / 4, 0.0005))
            pub.put(b"L" + struct.pack("<q", time.perf_counter_ns()) + pad)
        time.sleep(0.5)
        sent_lat = n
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
    finally:
        a.close()
        b.close()
    lat_us = np.asarray(latencies, dtype=np.float64) / 1e3
    return {"latency": {"sent": sent_lat, "received": len(latencies),
                        "p50_us": float(np.percentile(lat_us, 50)) if lat_us.size else None,
                        "p99_us": float(np.percentile(lat_us, 99)) if lat_us.size else None},
            "throughput": {"sent": sent + 1, "received": count[0], "msg_per_s": count[0] / took}}


def run_router_bench(cfg: RouterBenchConfig) -> dict:
    results = {"config": {"seconds": cfg.seconds, "rate_hz": cfg.rate_hz, "payload_bytes": cfg.payload_bytes},
               "direct": _case(None, cfg)}
    port = free_port()
    router = _start_router(port)
    try:
        results["via_router"] = _case(port, cfg)
    finally:
        router.send_signal(signal.SIGTERM)
        router.communicate(timeout=30)
    results["router_exit"] = router.returncode
    return results


def format_router_bench(r: dict) -> str:
    c = r["config"]
    lines = [f"{c['payload_bytes']} B at {c['rate_hz']:.0f} Hz for {c['seconds']} s, then 64 B flat out (BLOCK):"]
    for name in ("direct", "via_router"):
        lat, thr = r[name]["latency"], r[name]["throughput"]
        p50 = "n/a" if lat["p50_us"] is None else f"{lat['p50_us']:.0f}"
        p99 = "n/a" if lat["p99_us"] is None else f"{lat['p99_us']:.0f}"
        lines.append(f"  {name:<10} latency p50 {p50} us p99 {p99} us ({lat['received']}/{lat['sent']}) | "
                     f"throughput {thr['msg_per_s']:.0f} msg/s ({thr['received']}/{thr['sent']})")
    return "\n".join(lines)
