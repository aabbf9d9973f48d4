"""`softtwin analyze` on what `softtwin session` records (F1's emulated station over a pty, the
virtual camera through the radius stage): the whole issue-6 chain, as a user runs it."""

from __future__ import annotations

import json

import pytest

from st_helpers import bus_flags, run_softtwin


@pytest.mark.e2e
def test_analyze_a_recorded_session(tmp_path):
    rec = tmp_path / "session.mcap"
    p = run_softtwin("session", "--inputs", "steps", "--step-hold", "1", "--duration", "10", "--seed", "5",
                     "-o", str(rec), "--json", *bus_flags(), timeout=180)
    assert p.returncode == 0, p.stderr
    session = json.loads(p.stdout)
    assert session["samples"] > 40
    out = tmp_path / "analysis"
    p = run_softtwin("analyze", str(rec), "-o", str(out), "--json", timeout=120)
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout)
    assert s["robot"] == "flex1" and s["samples"] == session["samples"]
    assert s["camera_status"]["ok"] + s["camera_status"]["straight"] >= 0.95 * s["modalities"]["curvature"]["samples"]
    assert s["camera_status"]["degenerate"] == 0
    for name in ("pressure", "strain", "curvature"):
        assert s["modalities"][name]["outlier_percent"] < 10, name
    # the camera radius follows the emulated truth, and cleaning does not make it worse
    assert s["truth"]["pairs"] > 40
    assert s["truth"]["cleaned_rms_per_mm"] <= s["truth"]["raw_rms_per_mm"] + 1e-12
    assert s["truth"]["cleaned_rms_per_mm"] < 1e-3
    assert s["hysteresis"]["pressure-strain"]["bins_with_both_branches"] >= 3
    for name in s["files"]:
        assert (out / name).stat().st_size > 0, name
