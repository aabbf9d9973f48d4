"""The analysis report: CSV for tools, PNG plots and an HTML page for a person.

`analysis/` holds `samples.csv` (one row per sensor sample: raw and cleaned pressure and strain,
outlier flags, the branch, and the paired camera curvature/radius with its status), `camera.csv`
(one row per camera/radius sample), `outliers.csv` (every removed value: modality, stamp, value,
rolling median, sigmas off), `summary.json`, four plots (`modalities.png`, `pressure_strain.png`,
`pressure_radius.png`, `outliers.png`) and `index.html`.
"""

from __future__ import annotations

import csv
import html
import json
import math
from pathlib import Path

import numpy as np

from softtwin.analysis.analyze import AnalysisResult, camera_curvature, summary_dict

PLOTS = ("modalities.png", "pressure_strain.png", "pressure_radius.png", "outliers.png")
STATUS_NAMES = {0: "ok", 1: "no_fit", 2: "straight", 3: "degenerate"}


def _num(v) -> str:
    return "" if v is None or not math.isfinite(float(v)) else f"{float(v):.6g}"


def _radius(k: float) -> str:
    return "" if not math.isfinite(k) else ("inf" if k == 0 else f"{1.0 / abs(k):.6g}")


def write_csv(result: AnalysisResult, folder: Path) -> None:
    d = result.data
    t0 = int(d.t_ns[0])
    p, s = result.modalities["pressure"], result.modalities["strain"]
    cam = result.modalities.get("curvature")
    cam_of_sensor = np.full(len(d.t_ns), -1, dtype=np.int64)
    if cam is not None and result.camera_pair is not None:
        for ci, si in enumerate(result.camera_pair):
            if si >= 0:
                cam_of_sensor[si] = ci
    extra = [c for c in ("reference", "valve_duty", "board_time") if c in d.channels]
    with open(folder / "samples.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["stamp_ns", "t_s", "sample_index", "pressure_bar", "pressure_clean_bar", "pressure_outlier",
                    "strain_v", "strain_clean_v", "strain_outlier"] + extra
                   + ["branch", "camera_status", "curvature_per_mm", "curvature_clean_per_mm", "curvature_outlier",
                      "radius_clean_mm"])
        status = d.curvature["camera"].status if cam is not None else None
        for i in range(len(d.t_ns)):
            row = [int(d.t_ns[i]), f"{(d.t_ns[i] - t0) / 1e9:.6f}", int(d.sample_index[i]),
                   _num(p.raw[i]), _num(p.filtered.cleaned[i]), int(p.filtered.outlier[i]),
                   _num(s.raw[i]), _num(s.filtered.cleaned[i]), int(s.filtered.outlier[i])]
            row += [_num(d.channels[c][i]) for c in extra]
            row.append({1: "loading", -1: "unloading"}.get(int(result.direction[i]), ""))
            ci = cam_of_sensor[i]
            if ci >= 0:
                k = float(cam.filtered.cleaned[ci])
                row += [STATUS_NAMES.get(int(status[ci]), str(status[ci])), _num(cam.raw[ci]), _num(k),
                        int(cam.filtered.outlier[ci]), _radius(k)]
            else:
                row += ["", "", "", "", ""]
            w.writerow(row)
    if cam is not None:
        series = d.curvature["camera"]
        with open(folder / "camera.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["stamp_ns", "t_s", "status", "radius_mm", "curvature_per_mm", "curvature_clean_per_mm",
                        "outlier", "sensor_sample_index"])
            for i in range(len(series)):
                si = int(result.camera_pair[i])
                w.writerow([int(series.t_ns[i]), f"{(series.t_ns[i] - t0) / 1e9:.6f}",
                            STATUS_NAMES.get(int(series.status[i]), str(series.status[i])),
                            _num(series.radius_mm[i]) if series.status[i] == 0 else "",
                            _num(cam.raw[i]), _num(cam.filtered.cleaned[i]), int(cam.filtered.outlier[i]),
                            int(d.sample_index[si]) if si >= 0 else ""])
    with open(folder / "outliers.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["modality", "unit", "stamp_ns", "t_s", "value", "rolling_median", "sigmas_off"])
        for name, m in result.modalities.items():
            score = m.filtered.score(m.raw)
            for i in np.flatnonzero(m.filtered.outlier):
                w.writerow([name, m.unit, int(m.t_ns[i]), f"{(m.t_ns[i] - t0) / 1e9:.6f}", _num(m.raw[i]),
                            _num(m.filtered.median[i]), f"{score[i]:.2f}"])


def _plt():
    # lazy: pulls in matplotlib
    import matplotlib

    matplotlib.use("Agg")
    # lazy: pulls in matplotlib
    import matplotlib.pyplot as plt

    return plt


def _plot_modalities(result: AnalysisResult, folder: Path) -> None:
    plt = _plt()
    d = result.data
    t0 = int(d.t_ns[0])
    names = [n for n in ("pressure", "strain", "curvature") if n in result.modalities]
    fig, axes = plt.subplots(len(names), 1, figsize=(11, 2.8 * len(names)), sharex=True, squeeze=False)
    for ax, name in zip(axes[:, 0], names):
        m = result.modalities[name]
        t = (m.t_ns - t0) / 1e9
        ax.plot(t, m.raw, color="0.65", lw=0.8, label="raw")
        ax.plot(t, m.filtered.cleaned, color="C0", lw=1.2, label="cleaned")
        out = m.filtered.outlier
        ax.plot(t[out], m.raw[out], "x", color="red", ms=6, label=f"outliers ({int(out.sum())})")
        if name == "pressure" and "reference" in d.channels:
            ax.plot((d.t_ns - t0) / 1e9, d.channels["reference"], "--", color="k", lw=0.9, label="reference")
        if name == "curvature":
            truth = d.curvature.get("truth")
            if truth is not None and len(truth):
                ax.plot((truth.t_ns - t0) / 1e9, camera_curvature(truth), color="C2", lw=0.9, label="truth (sim)")
            failed = ~np.isfinite(m.raw)
            if failed.any():
                ax.plot(t[failed], np.zeros(int(failed.sum())), "|", color="C3", ms=10,
                        label=f"no fit ({int(failed.sum())})")
            ax.set_ylabel("camera curvature (1/mm)\nradius = 1 / curvature")
        else:
            ax.set_ylabel(f"{name} ({m.unit})")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right", ncol=5)
    axes[-1, 0].set_xlabel("time (s)")
    axes[0, 0].set_title(f"robot {d.robot}: the modalities over time, raw and cleaned")
    fig.tight_layout()
    fig.savefig(folder / PLOTS[0], dpi=100)
    plt.close(fig)


def _loop(ax, x, y, direction, branches, ylabel: str) -> None:
    ax.plot(x, y, "-", color="0.8", lw=0.5, zorder=0, label="path in time")
    for sign, colour, label in ((1, "C0", "loading"), (-1, "C1", "unloading")):
        sel = (direction == sign) & np.isfinite(x) & np.isfinite(y)
        ax.plot(x[sel], y[sel], ".", color=colour, ms=3, alpha=0.45, label=f"{label} ({int(sel.sum())})")
    ax.plot(branches.bin_centres, branches.loading, "-o", color="C0", ms=3, lw=1.5, label="loading, median per bin")
    ax.plot(branches.bin_centres, branches.unloading, "-o", color="C1", ms=3, lw=1.5, label="unloading, median per bin")
    ax.set_xlabel("pressure (bar, cleaned)")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")


def _radius_axis(ax) -> None:
    """A right-hand axis labelled in radius (mm) at the curvatures 1/R (radius is 1/curvature, so
    the ticks are uneven; a straight finger is curvature 0, radius infinite)."""
    lo, hi = ax.get_ylim()
    twin = ax.twinx()
    twin.set_ylim(lo, hi)
    radii = [r for r in (20, 25, 33, 40, 50, 70, 100, 150, 250, 500) if lo < 1.0 / r < hi]
    twin.set_yticks([1.0 / r for r in radii] + ([0.0] if lo <= 0.0 <= hi else []))
    twin.set_yticklabels([str(r) for r in radii] + (["inf"] if lo <= 0.0 <= hi else []))
    twin.set_ylabel("radius (mm)")


def _plot_loops(result: AnalysisResult, folder: Path) -> list[str]:
    plt = _plt()
    written = []
    p = result.modalities["pressure"].filtered.cleaned
    s = result.modalities["strain"].filtered.cleaned
    fig, ax = plt.subplots(figsize=(7, 5.5))
    _loop(ax, p, s, result.direction, result.loops["pressure-strain"], "strain (V, cleaned)")
    sm = result.loops["pressure-strain"].summary()
    gap = "" if sm["max_gap"] is None else f": widest gap {sm['max_gap']:.3f} V at {sm['at']:.2f} bar"
    ax.set_title(f"pressure - strain hysteresis{gap}", fontsize=10)
    fig.tight_layout()
    fig.savefig(folder / PLOTS[1], dpi=100)
    plt.close(fig)
    written.append(PLOTS[1])
    if "pressure-curvature" in result.loops:
        pair = result.camera_pair
        ok = pair >= 0
        px = np.where(ok, p[np.maximum(pair, 0)], np.nan)
        dirs = np.where(ok, result.direction[np.maximum(pair, 0)], 0)
        k = result.modalities["curvature"].filtered.cleaned
        fig, ax = plt.subplots(figsize=(7, 5.5))
        _loop(ax, px, k, dirs, result.loops["pressure-curvature"], "camera curvature (1/mm, cleaned)")

        _radius_axis(ax)
        sm = result.loops["pressure-curvature"].summary()
        gap = "" if sm["max_gap"] is None else f": widest gap {sm['max_gap']:.4f} 1/mm at {sm['at']:.2f} bar"
        ax.set_title(f"pressure - radius (curvature) hysteresis{gap}", fontsize=10)
        fig.tight_layout()
        fig.savefig(folder / PLOTS[2], dpi=100)
        plt.close(fig)
        written.append(PLOTS[2])
    return written


def _plot_outliers(result: AnalysisResult, folder: Path) -> None:
    plt = _plt()
    names = list(result.modalities)
    counts = [result.modalities[n].filtered.count for n in names]
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    bars = a.bar(names, counts, color=["C0", "C1", "C2"][: len(names)])
    for bar, n in zip(bars, names):
        m = result.modalities[n]
        a.annotate(f"{m.filtered.count} of {m.present}\n({100 * m.filtered.count / max(m.present, 1):.2f} %)",
                   (bar.get_x() + bar.get_width() / 2, bar.get_height()), ha="center", va="bottom", fontsize=8)
    failed = result.camera_status.get("no_fit", 0) + result.camera_status.get("degenerate", 0)
    if "curvature" in result.modalities:
        a.bar(["camera: no fit"], [failed], color="C3")
    a.set_ylim(0, 1.3 * max(counts + [failed, 1]))
    a.set_ylabel("values removed")
    a.set_title("outliers removed per modality (Hampel filter)", fontsize=10)
    for n in names:
        m = result.modalities[n]
        score = m.filtered.score(m.raw)
        score = score[np.isfinite(score)]
        if len(score):
            b.hist(np.clip(score, 0, 50), bins=np.linspace(0, 50, 51), histtype="step", label=n, log=True)
    k = max(c.k for c in result.config.filters.values())
    b.axvline(k, color="k", ls="--", lw=0.8, label=f"threshold k = {k:g}")
    b.set_xlabel("|value - rolling median| / sigma (clipped at 50)")
    b.set_ylabel("samples")
    b.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(folder / PLOTS[3], dpi=100)
    plt.close(fig)


def write_html(result: AnalysisResult, summary: dict, plots: list[str], folder: Path, sources: list[Path]) -> None:
    e = html.escape
    rows = "".join(
        f"<tr><td>{e(n)}</td><td>{e(m['unit'])}</td><td>{m['present']}</td><td>{m['outliers']}</td>"
        f"<td>{m['outlier_percent']:.2f} %</td><td>window {m['filter']['window']}, k {m['filter']['k']:g}, "
        f"floor {m['filter']['min_sigma']:g}</td></tr>" for n, m in summary["modalities"].items())
    loops = "".join(
        f"<tr><td>{e(n)}</td><td>{h['bins_with_both_branches']}</td><td>{_num(h['max_gap'])}</td>"
        f"<td>{_num(h.get('at'))}</td><td>{_num(h['max_gap_percent_of_span'])}</td></tr>"
        for n, h in summary["hysteresis"].items())
    cs = summary["camera_status"]
    truth = ""
    if summary["truth"]:
        t = summary["truth"]
        truth = (f"<p>Camera curvature against the emulated truth ({t['pairs']} pairs): RMS "
                 f"{_num(t['raw_rms_per_mm'])} 1/mm raw, {_num(t['cleaned_rms_per_mm'])} 1/mm cleaned.</p>")
    notes = "".join(f"<li>{e(n)}</li>" for n in summary["notes"]) or "<li>none</li>"
    imgs = "".join(f"<figure><img src='{e(p)}' alt='{e(p)}'></figure>" for p in plots)
    page = f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>softtwin analyze: {e(summary['robot'])}</title>
<style>body{{font-family:system-ui,sans-serif;margin:2em;max-width:1100px}}
table{{border-collapse:collapse}}td,th{{padding:2px 10px;text-align:right}}
td:first-child,th:first-child,td:last-child{{text-align:left}}img{{max-width:100%}}</style></head><body>
<h1>Station session: robot {e(summary['robot'])}</h1>
<p>{summary['samples']} sensor samples over {summary['duration_s']:.1f} s from {e(', '.join(map(str, sources)))};
{summary['camera_frames']} camera frames; camera fits: {cs['ok']} ok, {cs['straight']} straight, {cs['no_fit']} no fit,
{cs['degenerate']} degenerate (failed fits are missing values, never numbers).</p>
<h2>Outliers removed</h2>
<p>Per modality a Hampel identifier: a value is an outlier when it is more than k robust sigmas
(1.4826 &times; the median absolute deviation, at least the floor) from the median of the centred window;
it is replaced by that median.</p>
<table><tr><th>modality</th><th>unit</th><th>values</th><th>outliers</th><th>share</th><th>filter</th></tr>{rows}</table>
<h2>Hysteresis</h2>
<p>Loading and unloading branches (by the last pressure change); the gap is \
unloading minus loading at the same pressure.</p>
<table><tr><th>loop</th><th>bins</th><th>widest gap</th><th>at (bar)</th><th>% of span</th></tr>{loops}</table>
{truth}
<h2>Notes</h2><ul>{notes}</ul>
<p>Data: <a href="samples.csv">samples.csv</a>, <a href="camera.csv">camera.csv</a>,
<a href="outliers.csv">outliers.csv</a>, <a href="summary.json">summary.json</a>.</p>
<h2>Plots</h2>{imgs}
</body></html>
"""
    (folder / "index.html").write_text(page)


def _finite(obj):
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_finite(v) for v in obj]
    return obj


def write_report(result: AnalysisResult, sources: list[Path], folder: Path) -> dict:
    folder.mkdir(parents=True, exist_ok=True)
    summary = _finite(summary_dict(result))
    summary["sources"] = [str(s) for s in sources]
    write_csv(result, folder)
    _plot_modalities(result, folder)
    plots = [PLOTS[0]] + _plot_loops(result, folder)
    _plot_outliers(result, folder)
    plots.append(PLOTS[3])
    summary["files"] = ["samples.csv"] + (["camera.csv"] if "curvature" in result.modalities else []) + [
        "outliers.csv", "summary.json", "index.html"] + plots
    (folder / "summary.json").write_text(json.dumps(summary, indent=2))
    write_html(result, summary, plots, folder, sources)
    return summary
