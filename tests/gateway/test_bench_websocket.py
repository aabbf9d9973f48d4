"""`softtwin bench websocket` for real (fanout and bare server here, clients in another process), short:
every case has ours, the bare websockets broadcast beside it and the ratios of the two (no speed asserted)."""

from __future__ import annotations

import json

import pytest

from softtwin_bench.websocket import finish, format_websocket_bench, ratios_to_bare, run_websocket_bench

CASES = ("one_client", "many_clients", "saturated_one_client")


def test_every_case_has_ours_the_bare_library_and_the_ratio():
    r = run_websocket_bench(seconds=1.0, many=2)
    json.dumps(r)  # what --json prints
    for key in CASES:
        ours, bare = r[key], r[key]["bare"]
        for c in (ours, bare):
            assert "error" not in c, c
            assert c["published"] >= 1 and c["received"] >= 1
            assert c["max_ms"] >= c["p99_ms"] >= c["p50_ms"] > 0
            assert c["delivered_rate_hz"] > 0
            assert isinstance(c["all_ended_on_newest"], bool)
        assert bare["clients"] == ours["clients"]
        ratio = ours["ratio_to_bare"]
        assert ratio["p50"] == pytest.approx(ours["p50_ms"] / bare["p50_ms"])
        assert ratio["p99"] == pytest.approx(ours["p99_ms"] / bare["p99_ms"])
        assert ratio["delivered_rate"] == pytest.approx(ours["delivered_rate_hz"] / bare["delivered_rate_hz"])
    assert r["many_clients"]["bare"]["clients"] == 2
    # nothing is dropped at 60 Hz: the bare server sends each frame to each client
    assert r["one_client"]["bare"]["received"] == r["one_client"]["bare"]["published"]
    text = format_websocket_bench(r)
    assert text.count("bare websockets broadcast") == 3 and text.count("ours/bare") == 3
    assert "replaced (latest-wins)" in text  # the existing lines stay


def test_ratios_are_none_where_a_side_has_no_figure():
    assert ratios_to_bare({"p50_ms": 2.0, "p99_ms": 4.0, "delivered_rate_hz": 30.0},
                          {"p50_ms": 1.0, "p99_ms": 0.0, "delivered_rate_hz": None}) == \
        {"p50": 2.0, "p99": None, "delivered_rate": None}
    # a failed bare case gets no ratio, and finish still marks the newest message
    r = finish({"one_client": {"published": 3, "last_seq": [3], "p50_ms": 1.0, "bare": {"error": "boom"}}})
    assert r["one_client"]["all_ended_on_newest"] is True and "ratio_to_bare" not in r["one_client"]
