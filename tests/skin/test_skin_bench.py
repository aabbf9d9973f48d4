"""The skinning and shape benchmarks run and report what they promise (small sizes only)."""

import pytest

from softtwin_bench.skinning import plot_skinning, run_shape_bench, run_skinning_bench, skinning_table


def test_skinning_bench_small(tmp_path):
    r = run_skinning_bench(vertex_counts=(2_000, 5_000), influences=(1, 4), budget_s=0.01)
    assert {(row["method"], row["vertices"], row["influences"]) for row in r["rows"]} == {
        (m, n, k) for m in r["methods"] for n in (2_000, 5_000) for k in (1, 4)}
    assert all(row["median_ms"] > 0 for row in r["rows"])
    assert all(row["mean_influences"] <= row["influences"] for row in r["rows"])
    table = skinning_table(r)
    assert table.count("\n") == 5 and "blocks x4 (ms)" in table and "bare x4 (ms)" in table
    assert [(x["vertices"], x["influences"]) for x in r["ratios"]] == [(2_000, 1), (2_000, 4), (5_000, 1), (5_000, 4)]
    assert all(x["dense_over_bare"] > 0 for x in r["ratios"]) and "over the bare np.matmul" in table
    pytest.importorskip("matplotlib")
    png = plot_skinning(r, tmp_path / "skinning.png")
    assert (tmp_path / "skinning.png").stat().st_size > 1000 and png.endswith(".png")


def test_shape_bench_small():
    r = run_shape_bench(number=20, repeat=3)
    for key in ("solve_us", "solve_no_samples_us", "fit_spline_us", "pose_from_free_us", "scipy_cubicspline_us"):
        assert r[key] > 0
    assert r["target_us"] == 50.0
