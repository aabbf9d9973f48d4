"""`softtwin analyze` on a recorded station session: injected outliers removed, loops, report files."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from analysis_session import simulate, write_session

from softtwin.analysis.analyze import AnalysisConfig, analyze
from softtwin.analysis.load import load_session
from softtwin.analysis.report import PLOTS
from softtwin.cli.main import main


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    sensors, radii, truths, injected = simulate(hold_s=4.5)
    path = tmp_path_factory.mktemp("analysis") / "session.mcap"
    write_session(path, {"sensors/raw": sensors, "camera/radius": radii, "truth/radius": truths}, images=4)
    return path, injected, sensors, radii


def test_injected_outliers_are_removed_and_nothing_else(session):
    path, injected, sensors, _ = session
    data = load_session([path])
    assert data.robot == "flex1" and len(data.t_ns) == len(sensors) and data.camera_frames == 4
    assert set(data.curvature) == {"camera", "truth"}
    result = analyze(data)
    for name, known in (("pressure", injected.pressure), ("strain", injected.strain),
                        ("curvature", injected.curvature)):
        m = result.modalities[name]
        flagged = set(np.flatnonzero(m.filtered.outlier).tolist())
        assert set(known) <= flagged, (name, sorted(set(known) - flagged))
        assert len(flagged - set(known)) <= 2, (name, sorted(flagged - set(known)))
        # the cleaned value is back near its neighbours
        for i in known:
            neighbours = np.nanmedian(m.raw[[i - 2, i - 1, i + 1, i + 2]])
            assert abs(m.filtered.cleaned[i] - neighbours) < abs(m.raw[i] - neighbours) / 3
    # against the emulated truth the cleaned camera curvature is far better than the raw
    assert result.truth["cleaned_rms_per_mm"] < result.truth["raw_rms_per_mm"] / 3


def test_loops_show_the_plants_hysteresis(session):
    result = analyze(load_session([session[0]]))
    assert (result.direction == 1).any() and (result.direction == -1).any()
    for loop in ("pressure-strain", "pressure-curvature"):
        s = result.loops[loop].summary()
        assert s["bins_with_both_branches"] >= 6
        assert s["mean_gap"] > 0        # unloading above loading at the same pressure
        assert s["max_gap_percent_of_span"] > 5


def test_cli_writes_csv_plots_and_html(session, tmp_path, capsys):
    path, injected, sensors, _ = session
    out = tmp_path / "analysis"
    assert main(["analyze", str(path), "-o", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["modalities"]["pressure"]["outliers"] >= len(injected.pressure)
    for name in ("samples.csv", "camera.csv", "outliers.csv", "summary.json", "index.html") + PLOTS:
        assert (out / name).stat().st_size > 0, name
    with open(out / "samples.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(sensors)
    flagged = {int(r["sample_index"]) for r in rows if r["pressure_outlier"] == "1"}
    assert {int(sensors[i]["sample_index"]) for i in injected.pressure} <= flagged
    with open(out / "outliers.csv") as f:
        removed = list(csv.DictReader(f))
    assert {r["modality"] for r in removed} == {"pressure", "strain", "curvature"}
    page = (out / "index.html").read_text()
    assert all(p in page for p in PLOTS) and "Hampel" in page
    assert main(["analyze", str(path), "-o", str(out)]) == 0          # again into the same folder
    text = capsys.readouterr().out
    assert "outliers removed" in text and "index.html" in text


def test_a_wider_window_and_threshold_are_applied(session):
    data = load_session([session[0]])
    loose = analyze(data, AnalysisConfig.with_overrides(window=11, k=50.0))
    strict = analyze(data)
    assert loose.config.filters["strain"].window == 11
    assert loose.modalities["pressure"].filtered.count < strict.modalities["pressure"].filtered.count
