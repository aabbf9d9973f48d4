"""Performance guards (loose: 5x the measured figures) and the benchmark function's contract."""

from __future__ import annotations

import time

import numpy as np

from softtwin import msgs
from softtwin_bench.codec import format_codec_bench, run_codec_bench


def _best_us(fn, n):
    fn()
    best = float("inf")
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - t0) / n * 1e6)
    return best


def test_small_message_is_microseconds(registry):
    codec = registry.codec(msgs.SENSOR_FRAME)
    msg = {"header": msgs.header(1_700_000_000_000_000_000, "base"), "values": np.random.default_rng(0).random(30)}
    data = codec.encode(msg)
    # measured about 3 us each way; a regression to a per-element Python path would be 20-30 us
    assert _best_us(lambda: codec.encode(msg), 2000) < 25
    assert _best_us(lambda: codec.decode(data), 2000) < 25


def test_large_arrays_are_a_memcpy(registry):
    for type_name, field, dtype in [(msgs.MESH_VERTICES, "positions_mm", np.float32),
                                    (msgs.SPLINE, "points_mm", np.float64)]:
        codec = registry.codec(type_name)
        msg = {field: np.random.default_rng(1).random(300_000).astype(dtype)}
        data = codec.encode(msg)
        # measured 0.05-0.2 ms; mcap_ros2 takes about 100 ms
        assert _best_us(lambda: codec.encode(msg), 3) < 5_000
        assert _best_us(lambda: codec.decode(data), 3) < 5_000
        assert np.array_equal(codec.decode(data)[field], msg[field])


def test_run_codec_bench_contract():
    r = run_codec_bench(repeat=3, large_n=3000, reference_repeat=1)
    for label in ("small", "markers", "large_f32", "large_f64"):
        for key in ("encode_us", "decode_us", "encode_mcap_ros2_us", "decode_mcap_ros2_us"):
            assert r[f"{label}_{key}"] > 0
    assert r["large_f32_bytes"] > 12_000
    for label in ("small", "markers", "large_f32", "large_f64"):
        assert r[f"{label}_encode_ratio"] == r[f"{label}_encode_us"] / r[f"{label}_encode_mcap_ros2_us"]
    text = format_codec_bench(r)
    assert "mcap_ros2" in text and len(text.splitlines()) == 6
