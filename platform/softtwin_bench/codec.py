"""Codec benchmark: softtwin's CDR codec against mcap_ros2's pure-Python one (medians, us).

python -m softtwin_bench.codec            # prints the figures as JSON
"""

from __future__ import annotations

import json
import statistics
import time
from typing import Callable

import numpy as np

from softtwin import msgs


def _median_us(fn: Callable[[], object], repeat: int, batch: int) -> float:
    """Median over ``repeat`` samples of the mean time of ``batch`` calls, in us."""
    fn()  # warm-up (plans, caches)
    samples = []
    for _ in range(max(1, repeat)):
        t0 = time.perf_counter()
        for _ in range(batch):
            fn()
        samples.append((time.perf_counter() - t0) / batch * 1e6)
    return statistics.median(samples)


def run_codec_bench(repeat: int = 50, large_n: int = 300_000, reference_repeat: int = 3) -> dict:
    """Encode/decode medians in microseconds.

    ``small_*``: SensorFrame with a header and 30 float64 values; ``markers_*``: MarkerSet of
    10 3D markers (header, two strings, ids, 30 float64 positions, confidences);
    ``large_f32_*`` / ``large_f64_*``: ``large_n`` float32 (MeshVertices) / float64 (Spline)
    values. ``*_mcap_ros2_*``: the same with mcap_ros2 (lists in, lists out), sampled
    ``reference_repeat`` times for the large arrays (about 0.1 s per call).
    """
    # lazy: pulls in mcap_ros2
    from mcap_ros2._dynamic import generate_dynamic, serialize_dynamic

    reg = msgs.SchemaRegistry.default()
    rng = np.random.default_rng(0)
    head = msgs.header(1_700_000_000_123_456_789, "base")
    cases = {
        "small": (msgs.SENSOR_FRAME, {"header": head, "values": rng.random(30)}),
        "markers": (msgs.MARKER_SET, {
            "header": head, "source": "ffnn", "units": "mm", "dims": 3,
            "ids": np.arange(10, dtype=np.uint32), "positions": rng.random(30) * 100,
            "confidence": np.ones(10, np.float32)}),
        "large_f32": (msgs.MESH_VERTICES, {
            "header": head, "mesh_id": "body", "vertex_count": large_n // 3,
            "positions_mm": rng.random(large_n, dtype=np.float32)}),
        "large_f64": (msgs.SPLINE, {"header": head, "parameterisation": "arc_length", "dims": 3,
                                    "points_mm": rng.random(large_n)}),
    }
    out: dict = {"repeat": repeat, "large_n": large_n}
    for label, (type_name, msg) in cases.items():
        large = label.startswith("large")
        codec = reg.codec(type_name)
        data = codec.encode(msg)
        text = reg.schema_text(type_name)
        ref_enc = serialize_dynamic(type_name, text)[type_name]
        ref_dec = generate_dynamic(type_name, text)[type_name]
        plain = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in msg.items()}
        if ref_enc(plain) != data:
            raise AssertionError(f"{type_name}: bytes differ from mcap_ros2")
        batch = 1 if large else 200
        ref_repeat = reference_repeat if large else repeat
        out[f"{label}_encode_us"] = _median_us(lambda: codec.encode(msg), repeat, batch)
        out[f"{label}_decode_us"] = _median_us(lambda: codec.decode(data), repeat, batch)
        out[f"{label}_decode_view_us"] = _median_us(lambda: codec.decode(data, copy_unaligned=False), repeat, batch)
        out[f"{label}_encode_mcap_ros2_us"] = _median_us(lambda: ref_enc(plain), ref_repeat, 1 if large else 20)
        out[f"{label}_decode_mcap_ros2_us"] = _median_us(lambda: ref_dec(data), ref_repeat, 1 if large else 20)
        out[f"{label}_bytes"] = len(data)
        out[f"{label}_encode_ratio"] = out[f"{label}_encode_us"] / out[f"{label}_encode_mcap_ros2_us"]
        out[f"{label}_decode_ratio"] = out[f"{label}_decode_us"] / out[f"{label}_decode_mcap_ros2_us"]
    return out


CASES = {"small": "SensorFrame, 30 float64", "markers": "MarkerSet, 10 3D markers",
         "large_f32": "MeshVertices, float32", "large_f64": "Spline, float64"}


def format_codec_bench(r: dict) -> str:
    """Ours beside mcap_ros2's codec on the same messages (bytes checked equal), and ours / theirs."""
    lines = [f"CDR codec, medians of {r['repeat']} samples (large: {r['large_n']} values); mcap_ros2 is the "
             "reference (its bytes checked equal to ours)",
             f"  {'message':<26} {'bytes':>9}  {'encode us':>10} {'mcap_ros2':>10} {'ratio':>8}  "
             f"{'decode us':>10} {'mcap_ros2':>10} {'ratio':>8}"]
    for label, what in CASES.items():
        lines.append(f"  {what:<26} {r[label + '_bytes']:>9}  {r[label + '_encode_us']:>10.1f} "
                     f"{r[label + '_encode_mcap_ros2_us']:>10.1f} {r[label + '_encode_ratio']:>8.3g}  "
                     f"{r[label + '_decode_us']:>10.1f} {r[label + '_decode_mcap_ros2_us']:>10.1f} "
                     f"{r[label + '_decode_ratio']:>8.3g}")
    return "\n".join(lines)


if __name__ == "__main__":
    print(json.dumps(run_codec_bench(), indent=2))
