"""`softtwin bench pipeline`, a tiny run (1 s, 2 robots): the structure of the result, no timing assertions."""

from __future__ import annotations

import json
import math

import pytest

from softtwin_bench.pipeline import format_pipeline_bench, run_pipeline_bench, stamp_ns_of


def test_stamp_is_read_from_the_cdr_bytes(registry):
    from softtwin.msgs import ARMATURE_POSE, header

    data = registry.encode(ARMATURE_POSE, {"header": header(1_760_000_000_123_456_789, "base")})
    assert stamp_ns_of(data) == 1_760_000_000_123_456_789


@pytest.mark.e2e  # stage subprocesses over Zenoh on loopback
def test_tiny_pipeline_bench_has_every_figure(quick_model):
    r = run_pipeline_bench(quick_model, calls=200, skin_vertices=2000, skin_calls=20, rate_hz=200.0, seconds=1.0,
                           robots=2, robots_rate_hz=50.0, robots_seconds=1.0, startup_timeout_s=60.0)
    json.dumps(r)  # --json must work
    assert set(r["paper"]) == {"network_ms", "spline_bones_ms", "holistic_ms", "sensor_to_unity_ms", "fps"}
    for name in ("ffnn", "shape", "skin", "holistic"):
        part = r["steps"][name]
        assert part["n"] > 0 and math.isfinite(part["p50_us"]) and part["p99_us"] >= part["p50_us"] > 0, name
    h = r["steps"]["holistic"]
    assert h["model_outputs"] == 5 and h["free_parameters"] == 6 and h["model_test_rmse_rad"] < 0.05
    for name in ("network", "forward_kinematics", "sensor_to_armature"):
        assert h[name]["n"] == 200 and h[name]["p50_us"] > 0, name
    assert r["e2e_model"].startswith("trained for the run")
    assert r["steps"]["skin"]["vertices"] > 1000
    for name in ("sensor_to_armature", "sensor_to_armature_all_outputs", "decode_sensor_frame", "encode_armature"):
        assert r["in_process"][name]["n"] == 200
    z = r["zenoh"]
    assert "error" not in z, z.get("error")
    assert z["robots"] == 1 and z["processes"] == 2 and z["sent"] == 200
    assert z["sent"] == z["received"] + z["dropped"] and z["received"] > 0
    assert z["latency"]["n"] == z["received"] and z["latency"]["p50_us"] > 0
    assert set(z["stages"]) == {f"{robot}/{stage}" for robot in z["per_robot"] for stage in ("ffnn", "shape")}
    assert all("in" in s for s in z["stages"].values()), z["stages"]
    m = r["robots"]
    assert "error" not in m, m.get("error")
    assert m["robots"] == 2 and m["processes"] == 4 and len(m["per_robot"]) == 2
    assert m["sent"] == 100 and m["sent"] == m["received"] + m["dropped"]
    f = r["fused"]
    assert "error" not in f, f.get("error")
    assert f["frames"] == 100 and f["sensor_to_armature"]["n"] == 100 and f["bare_steps_same_pace"]["n"] == 100
    assert f["sensor_to_armature"]["p99_us"] >= f["sensor_to_armature"]["p50_us"] > 0
    assert math.isfinite(f["ratio_p50"]) and math.isfinite(f["ratio_p50_back_to_back"])
    assert f["chain_steps"]["ffnn"]["out"] == f["chain_steps"]["shape"]["out"] == f["published"]
    # another process recorded every stream of the chain, every frame (warm-up included)
    assert {k: f["recorded"].get(k) for k in ("sensors/raw", "markers", "spline", "armature")} == \
        dict.fromkeys(("sensors/raw", "markers", "spline", "armature"), f["published"])
    text = format_pipeline_bench(r)
    for label in ("paper", "network (ffnn step)", "spline + bones", "holistic (pose step: trained 16-10-5",
                  "network / forward kinematics", "sensor -> armature", "2 robots", "end-to-end model",
                  "fused chain", "bare ffnn + shape steps, same run, same pace", "fused/bare"):
        assert label in text, label


def test_an_e2e_model_that_is_not_one_is_refused(quick_model, tmp_path, capsys):
    from softtwin.cli.main import main

    for path in (quick_model, tmp_path / "absent.onnx"):
        assert main(["bench", "pipeline", "--e2e-model", str(path)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--e2e-model" in err[0]
