"""`softtwin bench gateway --parts latency`, a tiny run of 2 rounds: ours (ffnn, shape and gateway
processes, mosquitto, paho) and the bare chain on the same broker, the order swapped in round 2. The
structure and the ratios of the result, no timing assertions."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from softtwin_bench.gateway import format_gateway_bench, run_gateway_bench
from softtwin_bench.procs import MOSQUITTO

pytestmark = [pytest.mark.e2e, pytest.mark.skipif(not Path(MOSQUITTO).exists(), reason="mosquitto not installed")]


def test_latency_rounds_swap_the_order_and_report_median_ratios(quick_model):
    r = run_gateway_bench(quick_model, rate_hz=100.0, seconds=1.0, parts=("latency",), rounds=2,
                          startup_timeout_s=60.0)
    json.dumps(r)  # --json must work
    lat = r["latency"]
    rounds = lat["rounds"]
    assert [row["first"] for row in rounds] == ["ours", "bare"]
    for row in rounds:
        assert row["ours_p50_ms"] > 0 and row["bare_p50_ms"] > 0
        assert row["ratio_p50"] == pytest.approx(row["ours_p50_ms"] / row["bare_p50_ms"])
        assert row["ratio_p99"] == pytest.approx(row["ours_p99_ms"] / row["bare_p99_ms"])
    assert lat["ratio_p50"] == pytest.approx(sum(row["ratio_p50"] for row in rounds) / 2)  # median of two
    assert lat["received"] == lat["sent"] == 100 and lat["bare_chain"]["received"] == 100
    assert any(lat["sensor_to_mqtt"]["p50_ms"] == row["ours_p50_ms"] for row in rounds)  # one round in full
    assert math.isfinite(lat["gateway_step_p50_us"])
    text = format_gateway_bench(r)
    assert "2 rounds, the order swapped each round" in text and "(bare first)" in text


def test_rounds_below_one_are_refused(quick_model):
    with pytest.raises(ValueError, match="rounds"):
        run_gateway_bench(quick_model, parts=("latency",), rounds=0)
