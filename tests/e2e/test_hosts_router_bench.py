"""`softtwin bench router` runs both cases end to end: nothing lost, the router ends cleanly."""

from __future__ import annotations

import pytest

from softtwin_bench.router import RouterBenchConfig, format_router_bench, run_router_bench

pytestmark = pytest.mark.e2e


def test_router_bench_short_run_loses_nothing():
    r = run_router_bench(RouterBenchConfig(seconds=0.3, rate_hz=200.0, payload_bytes=64))
    for case in ("direct", "via_router"):
        lat, thr = r[case]["latency"], r[case]["throughput"]
        assert lat["received"] == lat["sent"] == 60, (case, lat)
        assert thr["received"] == thr["sent"] > 0, (case, thr)
        assert lat["p50_us"] > 0
    assert r["router_exit"] == 0
    assert "via_router latency p50" in format_router_bench(r)


def test_router_bench_config_refuses_nonsense():
    with pytest.raises(ValueError, match="> 0"):
        RouterBenchConfig(seconds=0)
    with pytest.raises(ValueError, match=">= 9"):
        RouterBenchConfig(payload_bytes=4)
