"""`softtwin bench radius` runs and reports every step (no timing thresholds: figures go in docs/benchmarks.md)."""

from __future__ import annotations

import json

from softtwin.curvature.extract import STEPS
from softtwin_bench.curvature import format_radius_bench
from st_helpers import run_softtwin


def test_bench_cli_reports_rates_steps_and_accuracy():
    p = run_softtwin("bench", "radius", "--seconds", "0.02", "--rounds", "2", "--json")
    assert p.returncode == 0, p.stderr
    r = json.loads(p.stdout)
    assert r["size"] == "1280x720" and r["target_fps"] == 100.0 and r["original_cpp_fps"] == [11.0, 18.0]
    assert r["rounds"] == 2 and "load_average" in r and "load_average_end" in r
    for name in ("default", "original order"):
        v = r[name]
        assert v["fps"] > 0 and v["stage_step_fps"] > 0 and v["frames"] >= 18
        assert len(v["rounds_fps"]) == 2 and v["bare_fps"] > 0 and v["ratio_to_bare"] > 0
        assert set(v["steps_ms"]) <= set(STEPS) and {"thin", "fit", "erode"} <= set(v["steps_ms"])
        # the default within the 2 % of the issue; the original's square kernel biases short radii a little
        assert v["max_error_percent"] < (2.0 if name == "default" else 3.0)
    text = format_radius_bench(r)
    assert "frames/s" in text and "ours/bare" in text and "original C++ 11-18" in text
    p = run_softtwin("bench", "radius", "--seconds", "0")
    assert p.returncode == 2 and "--seconds must be positive" in p.stderr and "Traceback" not in p.stderr
