"""`softtwin bench router`: what the hop through a `softtwin router` costs.

A publisher and a subscriber session in this process (one clock, so one-way
latency is exact) meet either directly (peer to peer) or as clients of a
`softtwin router` in its own process: latency of 256 B samples at a fixed rate,
then throughput of 64 B samples sent flat out with BLOCK congestion control
(nothing may be lost, so the figure is what gets through, not what was sent).
"""

from __future__ import annotations

import signal

import zenoh

from softtwin.bus.ports import free_port
from softtwin.bus.session import BusConfig, open_session
from softtwin_bench.hop import HopConfig, format_hop, format_ratios, hop_ratios, measure_hop, start_router

_KEY = "softtwin/@bench/router"

RouterBenchConfig = HopConfig


def _pair(via_router: int | None) -> tuple[zenoh.Session, zenoh.Session]:
    if via_router is not None:
        ep = f"tcp/127.0.0.1:{via_router}"
        bus = BusConfig(mode="client", connect=(ep,), multicast=False)
        return open_session(bus), open_session(bus)
    ep = f"tcp/127.0.0.1:{free_port()}"
    return (open_session(BusConfig(listen=(ep,), multicast=False)),
            open_session(BusConfig(connect=(ep,), listen=(), multicast=False)))


def _case(via_router: int | None, cfg: RouterBenchConfig) -> dict:
    a, b = _pair(via_router)
    try:
        return measure_hop(a, b, _KEY, cfg, match_timeout_s=10.0)
    finally:
        a.close()
        b.close()


def run_router_bench(cfg: RouterBenchConfig) -> dict:
    results = {"config": cfg.as_dict(), "direct": _case(None, cfg)}
    port = free_port()
    router = start_router("--listen", f"tcp/127.0.0.1:{port}", "--no-multicast")
    try:
        results["via_router"] = _case(port, cfg)
    finally:
        router.send_signal(signal.SIGTERM)
        router.communicate(timeout=30)
    results["router_exit"] = router.returncode
    results["ratios"] = {"via_router": hop_ratios(results["via_router"], results["direct"])}
    return results


def format_router_bench(r: dict) -> str:
    c = r["config"]
    lines = [f"{c['payload_bytes']} B at {c['rate_hz']:.0f} Hz for {c['seconds']} s, then 64 B flat out (BLOCK):"]
    lines += [format_hop(name, r[name], 10) for name in ("direct", "via_router")]
    if "ratios" in r:
        lines.append("ratio to the bare peer-to-peer hop of the same run:")
        lines.append(format_ratios("via_router", r["ratios"]["via_router"], "direct", 10))
    return "\n".join(lines)
