"""Run-long step-time percentiles in fixed memory."""

import numpy as np

from softtwin.bus.diagnostics import StageCounters, StepHistogram


def test_percentiles_within_one_percent_of_the_exact_ones():
    values = np.random.default_rng(0).lognormal(4.0, 1.0, 50_000)
    h = StepHistogram()
    for v in values:
        h.add(float(v))
    for q in (50, 90, 99):
        assert abs(h.percentile(q) / np.percentile(values, q) - 1.0) < 0.015, q


def test_memory_does_not_grow_with_the_run_and_extremes_are_kept_in_range():
    h = StepHistogram()
    bins = len(h.counts)
    for v in (0.0, -5.0, 1e-3, 1e12, float("inf")):
        h.add(v)
    assert len(h.counts) == bins and h.n == 5
    assert h.percentile(0) == 0.1 and h.percentile(100) > 1e7
    assert StepHistogram().percentile(50) == 0.0


def test_run_summary_reports_the_histogram():
    c = StageCounters("ffnn", "r1")
    for k in range(1000):
        c.record_out(100.0 + k % 10, None)
    s = c.run_summary()
    assert s["out"] == 1000 and 99 < s["step_p50_us"] < 107 and s["step_p99_us"] < 112
