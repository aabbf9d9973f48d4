"""The comparison report: CSV for tools, PNG plots and an HTML page for a person.

`report/` holds `errors.csv` (one row per truth instant: every marker's error, the tip error
and the curve distance; a `comparison` column tells the reconstruction from the control),
`summary.csv` and `summary.json` (statistics per comparison and metric), four plots and
`index.html`, which puts the headline numbers, the verdict, the notes and the plots on one page.
"""

from __future__ import annotations

import csv
import html
import json
import math
from pathlib import Path

import numpy as np

from softtwin.compare.run import CompareResult

PLOTS = ("errors_over_time.png", "per_marker.png", "tip_trajectory.png", "curve_distance.png")
CONTROL_FACTOR = 3.0
"""The control must be at least this many times worse for the comparison to be called discriminating."""


def _t0(result: CompareResult) -> int:
    starts = [int(c.t_ns[0]) for c in result.comparisons if len(c.t_ns)]
    return min(starts) if starts else 0


def write_csv(result: CompareResult, folder: Path) -> None:
    t0 = _t0(result)
    ids = sorted({int(i) for c in result.comparisons for i in c.marker_ids})
    with open(folder / "errors.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["comparison", "stamp_ns", "t_s"] + [f"marker_{i}_mm" for i in ids]
                   + ["tip_mm", "curve_mean_mm", "curve_max_mm"])
        for c in result.comparisons:
            col = {int(i): k for k, i in enumerate(c.marker_ids)}
            for n in range(len(c.t_ns)):
                row = [c.label, int(c.t_ns[n]), f"{(c.t_ns[n] - t0) / 1e9:.6f}"]
                row += [_num(c.marker_error_mm[n, col[i]]) if i in col else "" for i in ids]
                row += [_num(c.tip_error_mm[n]), _num(c.curve_mean_mm[n]), _num(c.curve_max_mm[n])]
                w.writerow(row)
    with open(folder / "summary.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["comparison", "metric", "n", "mean_mm", "rmse_mm", "median_mm", "p95_mm", "max_mm"])
        for c in result.comparisons:
            s = c.summary()
            rows = [("all markers", s["markers"])] + [(f"marker {i}", v) for i, v in s["per_marker"].items()]
            rows += [("tip", s["tip"]), ("curve distance (mean)", s["curve_mean"]),
                     ("curve distance (max)", s["curve_max"])]
            for metric, st in rows:
                w.writerow([c.label, metric, st["n"]] + [_num(st[k]) for k in ("mean", "rmse", "median", "p95", "max")])


def _num(v: float) -> str:
    return "" if not math.isfinite(float(v)) else f"{float(v):.6g}"


def summary_dict(result: CompareResult, sources: list[Path]) -> dict:
    out = {"sources": [str(s) for s in sources], "robot": result.robot, "prediction": result.prediction,
           "truth": result.truth, "notes": list(result.notes),
           "comparisons": [c.summary() for c in result.comparisons], "verdict": verdict(result)}
    if result.video_offset_s is not None:
        out["video_offset_s"] = result.video_offset_s
    if result.offset is not None:
        out["auto_offset"] = {"offset_s": result.offset.offset_s, "correlation": result.offset.correlation,
                              "runner_up": result.offset.runner_up, "overlap_s": result.offset.overlap_s}
    if result.video_frames:
        out["video"] = dict(result.video_frames)
    if result.control_permutation is not None:
        out["control_permutation"] = result.control_permutation
    if result.variants:
        out["variants"] = [v.summary() for v in result.variants]
    if result.bins:
        out["bins"] = result.bins
    return _finite(out)


def _finite(obj):
    """JSON has no NaN: missing statistics are null."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    if isinstance(obj, np.generic):
        return _finite(obj.item())
    return obj


def verdict(result: CompareResult) -> str:
    main = result.main
    if main is None or not len(main.t_ns):
        return "no comparison: " + ("; ".join(result.notes) or "no truth")
    s = main.summary()
    text = (f"marker RMSE {s['markers']['rmse']:.3f} mm, tip RMSE {s['tip']['rmse']:.3f} mm, "
            f"curve distance {s['curve_mean']['mean']:.3f} mm mean over {s['pairs']} instants")
    if len(result.comparisons) > 1:
        c = result.comparisons[1].summary()
        ratio = c["markers"]["rmse"] / s["markers"]["rmse"] if s["markers"]["rmse"] > 0 else float("inf")
        word = "discriminates" if ratio >= CONTROL_FACTOR else "does NOT clearly discriminate"
        text += (f"; the shuffled-input control gives {c['markers']['rmse']:.3f} mm ({ratio:.1f}x worse): "
                 f"the comparison {word} a wrong model")
    return text


def write_plots(result: CompareResult, folder: Path) -> list[str]:
    # lazy: pulls in matplotlib
    import matplotlib

    matplotlib.use("Agg")
    # lazy: pulls in matplotlib
    import matplotlib.pyplot as plt

    t0 = _t0(result)
    written = []
    comps = [c for c in result.comparisons if len(c.t_ns)]
    if not comps:
        return written
    fig, axes = plt.subplots(len(comps), 1, figsize=(10, 3.2 * len(comps)), squeeze=False, sharex=True)
    for ax, c in zip(axes[:, 0], comps):
        t = (c.t_ns - t0) / 1e9
        for k, i in enumerate(c.marker_ids):
            ax.plot(t, c.marker_error_mm[:, k], lw=0.8, label=f"marker {i}")
        ax.plot(t, c.tip_error_mm, lw=1.6, color="black", label="tip")
        ax.set_ylabel("error (mm)")
        ax.set_title(c.label)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=4, loc="upper right")
    axes[-1, 0].set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(folder / PLOTS[0], dpi=110)
    plt.close(fig)
    written.append(PLOTS[0])

    fig, ax = plt.subplots(figsize=(10, 3.6))
    width = 0.8 / len(comps)
    for j, c in enumerate(comps):
        data = [c.marker_error_mm[:, k][np.isfinite(c.marker_error_mm[:, k])] for k in range(len(c.marker_ids))]
        pos = np.arange(len(c.marker_ids)) + (j - (len(comps) - 1) / 2) * width
        ax.boxplot(data, positions=pos, widths=width * 0.9, showfliers=False, patch_artist=True,
                   boxprops={"facecolor": f"C{j}", "alpha": 0.5}, medianprops={"color": "black"})
        ax.plot([], [], color=f"C{j}", lw=6, alpha=0.5, label=c.label)
    ax.set_xticks(np.arange(len(comps[0].marker_ids)), [f"marker {i}" for i in comps[0].marker_ids])
    ax.set_ylabel("error (mm)")
    ax.set_yscale("symlog", linthresh=0.1)
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=8, loc="upper left")
    ax.set_title("error per marker (box: quartiles, whiskers: 1.5 IQR)")
    fig.tight_layout()
    fig.savefig(folder / PLOTS[1], dpi=110)
    plt.close(fig)
    written.append(PLOTS[1])

    main = comps[0]
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    t = (main.t_ns - t0) / 1e9
    for d, name in enumerate(("x", "y")):
        axes[0].plot(t, main.truth_mm[:, -1, d], color=f"C{d}", lw=2.2, alpha=0.5, label=f"truth tip {name}")
        axes[0].plot(t, main.pred_mm[:, -1, d], color=f"C{d}", lw=0.9, label=f"reconstructed tip {name}")
    axes[0].set_xlabel("time (s)")
    axes[0].set_ylabel("mm (base frame)")
    axes[0].legend(fontsize=7)
    axes[0].grid(alpha=0.3)
    axes[1].plot(main.truth_mm[:, -1, 0], main.truth_mm[:, -1, 1], lw=2.2, alpha=0.5, label="truth")
    axes[1].plot(main.pred_mm[:, -1, 0], main.pred_mm[:, -1, 1], lw=0.8, label="reconstruction")
    if len(comps) > 1:
        axes[1].plot(comps[1].pred_mm[:, -1, 0], comps[1].pred_mm[:, -1, 1], lw=0.5, alpha=0.6, label=comps[1].label)
    axes[1].set_aspect("equal", adjustable="datalim")
    axes[1].set_xlabel("x (mm)")
    axes[1].set_ylabel("y (mm)")
    axes[1].set_title("tip path")
    axes[1].legend(fontsize=7)
    axes[1].grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(folder / PLOTS[2], dpi=110)
    plt.close(fig)
    written.append(PLOTS[2])

    fig, ax = plt.subplots(figsize=(10, 3.2))
    for j, c in enumerate(comps):
        tc = (c.t_ns - t0) / 1e9
        ax.plot(tc, c.curve_mean_mm, lw=1.0, color=f"C{j}", label=f"{c.label}: mean")
        ax.plot(tc, c.curve_max_mm, lw=0.6, ls="--", color=f"C{j}", label=f"{c.label}: max")
    ax.set_yscale("log")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("distance (mm)")
    ax.set_title("distance of the truth curve from the reconstructed spline")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(folder / PLOTS[3], dpi=110)
    plt.close(fig)
    written.append(PLOTS[3])
    return written


def _stat_cells(st: dict) -> str:
    return "".join(f"<td>{_num(st[k]) or '&ndash;'}</td>" for k in ("mean", "rmse", "median", "p95", "max"))


def write_html(result: CompareResult, summary: dict, plots: list[str], folder: Path) -> None:
    e = html.escape
    rows = []
    for c in summary["comparisons"]:
        label = e(c["label"])
        rows.append(f"<tr class='head'><td>{label}</td><td>all markers</td><td>{c['markers']['n']}</td>"
                    f"{_stat_cells(c['markers'])}</tr>")
        for i, st in c["per_marker"].items():
            rows.append(f"<tr><td></td><td>marker {e(str(i))}</td><td>{st['n']}</td>{_stat_cells(st)}</tr>")
        for name, key in (("tip", "tip"), ("curve distance, mean", "curve_mean"), ("curve distance, max", "curve_max")):
            rows.append(f"<tr><td></td><td>{name}</td><td>{c[key]['n']}</td>{_stat_cells(c[key])}</tr>")
    notes = "".join(f"<li>{e(n)}</li>" for n in summary["notes"]) or "<li>none</li>"
    align = ""
    if "auto_offset" in summary:
        a = summary["auto_offset"]
        runner_up = "&ndash;" if a["runner_up"] is None else f"{a['runner_up']:.3f}"
        align = (f"<p>Video offset estimated from the motion: <b>{a['offset_s']:.4f} s</b> "
                 f"(correlation {a['correlation']:.3f}, best elsewhere {runner_up}, "
                 f"overlap {a['overlap_s']:.1f} s).</p>")
    elif "video_offset_s" in summary:
        align = f"<p>Video offset given: <b>{summary['video_offset_s']:.4f} s</b>.</p>"
    imgs = "".join(f"<figure><img src='{e(p)}' alt='{e(p)}'></figure>" for p in plots)
    variants = _variants_html(summary.get("variants", []))
    page = f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>softtwin compare: {e(result.robot)}</title>
<style>body{{font-family:system-ui,sans-serif;margin:2em;max-width:1100px}}
table{{border-collapse:collapse}}td,th{{padding:2px 10px;text-align:right}}
td:nth-child(-n+2),th:nth-child(-n+2){{text-align:left}}
tr.head td{{border-top:1px solid #888;font-weight:bold}}.verdict{{font-size:1.2em;background:#eef;padding:.6em}}
img{{max-width:100%}}</style></head><body>
<h1>Reconstruction vs ground truth: robot {e(result.robot)}</h1>
<p class="verdict">{e(summary['verdict'])}</p>
<p>Reconstruction <code>{e(result.prediction)}</code> against truth <code>{e(result.truth or 'none')}</code>,
from {e(', '.join(summary['sources']))}. Errors in mm in the robot base frame; the curve distance is the distance
of the spline through the truth markers from the reconstructed spline.</p>
{align}
<h2>Notes</h2><ul>{notes}</ul>
<h2>Summary</h2>
<table><tr><th>comparison</th><th>metric</th><th>n</th><th>mean</th><th>RMSE</th><th>median</th><th>p95</th><th>max</th></tr>
{''.join(rows)}</table>
{variants}
<p>Data: <a href="errors.csv">errors.csv</a>, <a href="summary.csv">summary.csv</a>,
<a href="summary.json">summary.json</a>.</p>
<h2>Plots</h2>{imgs}
</body></html>
"""
    (folder / "index.html").write_text(page)


def _variants_html(variants: list[dict]) -> str:
    """Both variants side by side: markers from each armature by forward kinematics, bones against the truth."""
    if not variants:
        return ""
    e = html.escape

    def cell(part: dict | None) -> str:
        return "<td>&ndash;</td>" if not part or part.get("rmse") is None else f"<td>{part['rmse']:.3f}</td>"

    rows = "".join(f"<tr><td>{e(v['label'])}</td><td><code>{e(v['stream'])}</code></td>"
                   f"<td>{v.get('marker_pairs', v.get('bone_pairs', 0))}</td>{cell(v.get('markers'))}"
                   f"{cell(v.get('tip'))}{cell(v.get('bone_position_mm'))}{cell(v.get('bone_orientation_deg'))}</tr>"
                   for v in variants)
    return ("<h2>Variants</h2><p>Each armature's markers recovered by forward kinematics against the truth markers; "
            "bones against <code>truth/armature</code> over the moving bones (RMSE).</p>"
            "<table><tr><th>variant</th><th>stream</th><th>pairs</th><th>markers, mm</th><th>tip, mm</th>"
            f"<th>bone position, mm</th><th>bone orientation, deg</th></tr>{rows}</table>")


def write_report(result: CompareResult, sources: list[Path], folder: Path) -> dict:
    folder.mkdir(parents=True, exist_ok=True)
    summary = summary_dict(result, sources)
    (folder / "summary.json").write_text(json.dumps(summary, indent=2))
    write_csv(result, folder)
    plots = write_plots(result, folder)
    write_html(result, summary, plots, folder)
    return summary
