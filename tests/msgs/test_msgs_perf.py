"""What keeps the codec fast, checked by structure, not by a clock (speed lives in `softtwin bench codec`),
and the benchmark function's contract."""

from __future__ import annotations

import numpy as np

from softtwin import msgs
from softtwin_bench.codec import format_codec_bench, run_codec_bench


def test_large_arrays_decode_as_views_of_the_payload(registry):
    """A 300 k array is one memcpy to encode and none to decode: the decoded array views the payload."""
    for type_name, field, dtype in [(msgs.MESH_VERTICES, "positions_mm", np.float32),
                                    (msgs.SPLINE, "points_mm", np.float64)]:
        codec = registry.codec(type_name)
        msg = {field: np.random.default_rng(1).random(300_000).astype(dtype)}
        data = codec.encode(msg)
        view = codec.decode(data, copy_unaligned=False)[field]
        assert np.array_equal(view, msg[field])
        assert np.shares_memory(view, np.frombuffer(data, dtype=np.uint8))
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
