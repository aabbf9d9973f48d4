"""What the viz stage costs per output beside the skin step it follows: `python -m softtwin_bench.viz`.

Both run on the same armature of the virtual actuator through their real cores (the skin stage's
`step` at each mesh density, the viz stage's `step` plus the CDR encoding of its two messages,
which the node does in `put`), as medians and minima of many calls on this machine. Rate-limited
calls (three of four armatures at 100 Hz) return before any of this work.
"""

from __future__ import annotations

import json
import statistics
import sys
import time

import numpy as np

from softtwin import msgs
from softtwin.msgs import SchemaRegistry
from softtwin.profiles import load_profile


def _times_us(fn, runs: int) -> list[float]:
    fn()
    out = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t0) * 1e6)
    return out


def _bent(profile, radius_mm: float) -> np.ndarray:
    """The profile's markers on an arc after the rigid base (2-D, the bending plane)."""
    s = np.array(profile.markers.rest_s_mm)
    base = profile.markers.rest_s_mm[0]
    th = np.clip((s - base) / radius_mm, 0.0, None)
    x = np.where(s <= base, s, base + radius_mm * np.sin(th))
    y = np.where(s <= base, 0.0, radius_mm * (1 - np.cos(th)))
    return np.c_[x, y].ravel()


def run_viz_bench(vertex_counts=(10_000, 100_000), runs: int = 200) -> list[dict]:
    # lazy: pulls in scipy
    from softtwin.pipeline.runner import PipelineConfig, make_core
    reg = SchemaRegistry.default()
    profile = load_profile("bellows-finger")
    rows = []
    for n in vertex_counts:
        config = PipelineConfig(source="none", mesh_vertices=n, stages=("shape", "skin", "viz"))
        shape, skin, viz = (make_core(s, profile, config, "bench") for s in ("shape", "skin", "viz"))
        t_topo = time.perf_counter()
        viz.feed("mesh/topology", skin.topology_message(msgs.header(0)))
        decimate_ms = (time.perf_counter() - t_topo) * 1e3
        hdr = msgs.header(1_760_000_000_000_000_000, "base")
        markers = {"header": hdr, "source": "ffnn", "units": "mm", "dims": 2,
                   "ids": np.arange(profile.markers.count, dtype=np.uint32), "positions": _bent(profile, 70.0)}
        out = shape.step(markers)
        arm = reg.decode(msgs.ARMATURE_POSE, reg.encode(msgs.ARMATURE_POSE, out["armature"]))
        viz.feed("markers", markers)
        viz.feed("spline", reg.decode(msgs.SPLINE, reg.encode(msgs.SPLINE, out["spline"])))

        def skin_step():
            skin._last_ns = None
            return skin.step(arm)

        viz.feed("mesh", reg.decode(msgs.MESH_VERTICES, reg.encode(msgs.MESH_VERTICES, skin_step())))

        def viz_step():
            viz._last_ns = None
            return viz.step(arm)

        def viz_encoded():
            o = viz_step()
            return reg.encode(msgs.MARKER_ARRAY, o["viz/markers"]), reg.encode(msgs.TF_MESSAGE, o["viz/tf"])

        sizes = [len(b) for b in viz_encoded()]
        row = {"vertices": n, "decimated_points": viz.decimation.n_points, "decimate_ms_once": round(decimate_ms, 1),
               "marker_array_bytes": sizes[0], "tf_bytes": sizes[1]}
        for name, fn in (("skin_step", skin_step), ("viz_step", viz_step), ("viz_step_and_encode", viz_encoded)):
            t = _times_us(fn, runs)
            row[f"{name}_us_median"] = round(statistics.median(t), 1)
            row[f"{name}_us_min"] = round(min(t), 1)
        rows.append(row)
    return rows


def main(argv=None) -> int:
    rows = run_viz_bench()
    print(json.dumps(rows, indent=2))
    print(f"{'vertices':>9} {'points':>7} {'skin us':>9} {'viz us':>8} {'viz+enc us':>11} {'array kB':>9}",
          file=sys.stderr)
    for r in rows:
        print(f"{r['vertices']:>9} {r['decimated_points']:>7} {r['skin_step_us_median']:>9} "
              f"{r['viz_step_us_median']:>8} {r['viz_step_and_encode_us_median']:>11} "
              f"{r['marker_array_bytes'] / 1e3:>9.1f}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
