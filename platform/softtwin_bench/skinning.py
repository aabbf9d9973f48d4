"""Skinning and shape benchmarks: the paper's scalability figure (skinning cost against vertex count
and influences per vertex) and the cost of the spline plus bone placement.

``run_skinning_bench()`` -> dict, ``skinning_table(results)`` -> markdown, ``plot_skinning(results, png)``
(needs matplotlib), ``run_shape_bench()`` -> dict. Figures are medians of many frames or calls.
"""

from __future__ import annotations

import functools
import os
import platform as _platform
import statistics
import time
import timeit

import numpy as np

from softtwin.profiles import load_profile

TARGETS_MS = {100_000: 1.0, 1_000_000: 15.0}     # 4 influences, per frame
SHAPE_TARGET_US = 50.0


def _machine() -> dict:
    return {"python": _platform.python_version(), "numpy": np.__version__, "cpus": os.cpu_count(),
            "machine": _platform.machine()}


def _frame_times(fn, min_runs: int, budget_s: float, max_runs: int = 500) -> list[float]:
    fn()                                                    # warm-up (first touch of the buffers)
    times = []
    start = time.perf_counter()
    while len(times) < max_runs and (len(times) < min_runs or time.perf_counter() - start < budget_s):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return times


def run_skinning_bench(vertex_counts=(10_000, 100_000, 1_000_000), influences=(1, 2, 4),
                       methods=("dense", "blocks", "blocks-2threads", "gather", "bare"), profile=None,
                       budget_s: float = 0.5, seed: int = 0, progress=None) -> dict:
    """Skinning cost in ms per frame (median) for each vertex count, influence count and method.

    ``dense``: the (N x 4B) @ (4B x 3) float32 product into a reused buffer; ``blocks``: the
    per-run products of the columns each run of vertices uses (what ``method="auto"`` picks for
    this mesh); both in single-threaded row chunks (the default); ``blocks-2threads``: whole block
    products on numpy's default BLAS threads (fast on an idle machine, erratic on a shared one);
    ``gather``: the per-influence reference loop; ``bare``: numpy alone doing the dense product (one
    ``np.matmul`` of the same matrices), so ``ratios`` gives ours (dense) over the bare library. The rigs
    are the procedural bellows mesh with a ramp wide enough that most vertices have ``k`` influences (the
    weights are limited to ``k``).
    ``progress(str)`` is called before each measurement if given.
    """
    # lazy: pulls in scipy
    from softtwin.shape import ArmatureSolver, pose_matrices
    from softtwin.skin import LinearBlendSkinning, bellows_rig

    prof = profile or load_profile("bellows-finger")
    core = ArmatureSolver(prof)
    rng = np.random.default_rng(seed)
    pos, quat = core.pose_from_free(np.cumsum(rng.uniform(0.0, 0.45, len(core.layout.free_names))))
    pose = pose_matrices(pos, quat)
    rows = []
    for n in vertex_counts:
        for k in influences:
            rig = bellows_rig(prof, n, ramp_mm=3.0 * prof.actuator.bellow_pitch_mm, max_influences=k)
            lbs = LinearBlendSkinning(rig, method="dense")
            lbs2 = (LinearBlendSkinning(rig, method="blocks", chunked=False)
                    if "blocks-2threads" in methods else None)
            lbsb = LinearBlendSkinning(rig, method="blocks") if "blocks" in methods else None
            mean_infl = float((rig.weights > 0).sum(axis=1).mean())
            out = np.empty((rig.n_vertices, 3), dtype=np.float32)
            for method in methods:
                if progress:
                    progress(f"{method} {n} vertices x {k}")
                # partial binds this iteration's objects now (the loop deletes them at its end; fn is
                # dropped after timing so the del below still frees them)
                if method == "dense":
                    fn = functools.partial(lbs.deform, pose, out=out)
                    min_runs = 20
                elif method == "blocks":
                    fn = functools.partial(lbsb.deform, pose, out=out)
                    min_runs = 20
                elif method == "blocks-2threads":
                    fn = functools.partial(lbs2.deform, pose, out=out)
                    min_runs = 20
                elif method == "gather":
                    fn = functools.partial(lbs.deform_gather, pose, k)
                    min_runs = 5
                elif method == "bare":
                    # the bare library doing the same work: the dense product alone, one np.matmul of the
                    # skinning matrix and this pose's bone matrices, nothing of ours around it
                    fn = functools.partial(np.matmul, lbs._a, lbs.bone_matrix_stack(pose).copy(), out=out)
                    min_runs = 20
                else:
                    raise ValueError(f"unknown method {method!r}")
                t = _frame_times(fn, min_runs, budget_s)
                del fn
                rows.append({"method": method, "vertices": int(n), "actual_vertices": rig.n_vertices,
                             "influences": int(k), "mean_influences": round(mean_infl, 3),
                             "median_ms": statistics.median(t) * 1e3,
                             "p90_ms": float(np.percentile(t, 90)) * 1e3, "runs": len(t)})
            del lbs, lbs2, lbsb, rig, out
    cells = {(r["method"], r["vertices"], r["influences"]): r["median_ms"] for r in rows}
    ratios = [{"vertices": int(n), "influences": int(k),
               "dense_over_bare": cells[("dense", n, k)] / cells[("bare", n, k)]}
              for n in vertex_counts for k in influences
              if ("dense", n, k) in cells and cells.get(("bare", n, k))]
    return {"bench": "skinning", "ratios": ratios, "bones": len(prof.bones), "dtype": "float32", "machine": _machine(),
            "vertex_counts": [int(n) for n in vertex_counts], "influences": [int(k) for k in influences],
            "methods": list(methods), "targets_ms": {str(n): v for n, v in TARGETS_MS.items()}, "rows": rows}


def skinning_table(results: dict) -> str:
    """The results as a markdown table: one row per vertex count, one column per method x influences."""
    methods, infl = results["methods"], results["influences"]
    cells = {(r["method"], r["vertices"], r["influences"]): r["median_ms"] for r in results["rows"]}
    head = "| vertices | " + " | ".join(f"{m} x{k} (ms)" for m in methods for k in infl) + " |"
    sep = "|---:|" + "---:|" * (len(methods) * len(infl))
    lines = [head, sep]
    for n in results["vertex_counts"]:
        vals = [cells.get((m, n, k)) for m in methods for k in infl]
        lines.append(f"| {n:,} | " + " | ".join("-" if v is None else f"{v:.3g}" for v in vals) + " |")
    if results.get("ratios"):
        lines.append("")
        lines.append("dense (single-threaded row chunks) over the bare np.matmul of the same matrices (numpy's "
                     "default BLAS threads), same run: " + ", ".join(
            f"{r['vertices']:,} x{r['influences']} {r['dense_over_bare']:.2f}" for r in results["ratios"]))
    return "\n".join(lines)


def plot_skinning(results: dict, path_png) -> str:
    """Cost per frame against vertex count, one line per method and influence count, log-log,
    with the targets; written to ``path_png``. Needs matplotlib."""
    try:
        # lazy: pulls in matplotlib
        import matplotlib
        matplotlib.use("Agg")
        # lazy: pulls in matplotlib
        import matplotlib.pyplot as plt
    except ImportError as exc:                               # pragma: no cover - depends on the install
        raise RuntimeError("plot_skinning needs matplotlib (pip install matplotlib)") from exc
    fig, ax = plt.subplots(figsize=(7, 5))
    markers = {1: "o", 2: "s", 3: "^", 4: "D"}
    styles = {"dense": ":", "blocks": "-", "blocks-2threads": "-.", "gather": "--"}
    colours = {"dense": "tab:gray", "blocks": "tab:blue", "blocks-2threads": "tab:green", "gather": "tab:orange"}
    for method in results["methods"]:
        for k in results["influences"]:
            pts = sorted((r["actual_vertices"], r["median_ms"]) for r in results["rows"]
                         if r["method"] == method and r["influences"] == k)
            if pts:
                x, y = zip(*pts)
                ax.plot(x, y, styles.get(method, ":"), marker=markers.get(k, "x"), color=colours.get(method),
                        label=f"{method}, {k} influence{'s' if k > 1 else ''}")
    for n, ms in TARGETS_MS.items():
        ax.plot([n], [ms], "r*", markersize=12)
        ax.annotate(f"target {ms:g} ms", (n, ms), textcoords="offset points", xytext=(6, -12), color="r")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("vertices")
    ax.set_ylabel("ms per frame (median)")
    ax.set_title(f"Linear blend skinning, {results['bones']} bones, {results['dtype']}, numpy")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(str(path_png), dpi=120)
    plt.close(fig)
    return str(path_png)


def run_shape_bench(profile=None, number: int = 1000, repeat: int = 15, seed: int = 0,
                    radius_mm: float = 50.0) -> dict:
    """Spline + bone placement cost in us per call (median over ``repeat`` batches of ``number``
    calls of ``ArmatureSolver.solve``), for markers on an arc of ``radius_mm`` with 0.05 mm noise, next
    to scipy's CubicSpline construction and evaluation for the same markers."""
    # lazy: pulls in scipy
    from scipy.interpolate import CubicSpline

    # lazy: pulls in scipy
    from softtwin.shape import ArmatureSolver, fit_spline

    prof = profile or load_profile("bellows-finger")
    core = ArmatureSolver(prof)
    no_samples = ArmatureSolver(prof, sample_count=0)
    two_refinements = ArmatureSolver(prof, refinements=2)
    rng = np.random.default_rng(seed)
    s = np.asarray(prof.markers.rest_s_mm) - prof.markers.rest_s_mm[0]
    markers = np.c_[prof.markers.rest_s_mm[0] + radius_mm * np.sin(s / radius_mm),
                    radius_mm * (1.0 - np.cos(s / radius_mm))]
    markers[1:] += rng.normal(0.0, 0.05, markers[1:].shape)

    def per_call(fn) -> float:
        fn()
        return statistics.median(timeit.repeat(fn, number=number, repeat=repeat)) / number * 1e6

    knots = fit_spline(markers, refinements=0).knots
    u = np.asarray([b.rest_s_mm for b in prof.bones]) - prof.markers.rest_s_mm[0]

    def scipy_baseline():
        cs = CubicSpline(knots, markers)
        return cs(u), cs(u, 1)

    free = core.solve(markers).free
    return {"bench": "shape", "machine": _machine(), "markers": int(len(s)), "bones": len(prof.bones),
            "samples": core.config.sample_count, "refinements": core.config.refinements,
            "solve_us": per_call(lambda: core.solve(markers)),
            "solve_no_samples_us": per_call(lambda: no_samples.solve(markers)),
            "solve_2_refinements_us": per_call(lambda: two_refinements.solve(markers)),
            "fit_spline_us": per_call(lambda: fit_spline(markers)),
            "pose_from_free_us": per_call(lambda: core.pose_from_free(free)),
            "scipy_cubicspline_us": per_call(scipy_baseline),
            "target_us": SHAPE_TARGET_US}
