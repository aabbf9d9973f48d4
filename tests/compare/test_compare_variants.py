"""`softtwin compare` scores both variants side by side: the live marker variant of a demo recording and the
holistic variant reprocessed over the same sensor frames; forward kinematics and the bone error pieces."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from softtwin.bus.ports import free_port
from softtwin.cli.main import main
from softtwin.compare.tracks import ArmatureTrack
from softtwin.compare.variants import HOLISTIC_VARIANT, MARKERS_VARIANT, bone_errors, nearest_pairs, rotation_angle_deg
from softtwin.profiles import load_profile
from softtwin.shape.armature import planar_quaternions
from softtwin.shape.forward import ArmatureMarkers

PROFILE = load_profile("bellows-finger")


def test_forward_kinematics_of_the_true_armature_gives_the_true_markers():
    """On arcs with markers glued exactly at the bellow boundaries (the default rod glues them off by
    SD 0.7 mm, so forward kinematics of the nominal armature cannot land on them)."""
    from softtwin.sim.actuator import SimConfig, VirtualActuator
    from softtwin.sim.kinematics import BendConfig
    from softtwin.sources.live import truth_messages

    act = VirtualActuator(PROFILE, seed=4, config=SimConfig(bend=BendConfig(model="arcs", marker_offset_sd_mm=0.0)))
    fk = ArmatureMarkers(PROFILE)
    worst = 0.0
    for i in range(300):
        sample = act.step_auto(0.01, t_ns=i * 10_000_000)
        truth = truth_messages(PROFILE, sample)
        arm = truth["truth/armature"]
        got = fk(arm["positions_mm"], arm["orientations_xyzw"])
        worst = max(worst, float(np.abs(got[:, :2] - np.reshape(truth["truth/markers"]["positions"], (-1, 2))).max()))
    assert worst < 1e-9, worst


def test_forward_kinematics_between_bones_follows_the_arc():
    from dataclasses import replace

    prof = replace(PROFILE, markers=replace(PROFILE.markers, rest_s_mm=(15.0, 23.5, 32.0, 49.0, 66.0, 108.0)))
    bones = len(prof.bones)
    pos = np.array([[b.rest_s_mm, 0.0, 0.0] for b in prof.bones])
    theta = np.zeros(bones)
    theta[2:] = 0.4                      # bellow 1 (15 -> 32 mm) turns by 0.4 rad, the rest is straight
    r = 17.0 / 0.4
    pos[2:, :] = [15.0 + r * np.sin(0.4), r * (1 - np.cos(0.4)), 0.0]
    got = ArmatureMarkers(prof)(pos, planar_quaternions(theta))
    np.testing.assert_allclose(got[1], [15.0 + r * np.sin(0.2), r * (1 - np.cos(0.2)), 0.0], atol=1e-9)
    tip = pos[-1] + 8.0 * np.array([np.cos(0.4), np.sin(0.4), 0.0])   # 8 mm beyond the tip bone, straight
    np.testing.assert_allclose(got[-1], tip, atol=1e-9)


def test_bone_error_pieces():
    q = planar_quaternions(np.array([0.0, 0.3, -0.5]))
    np.testing.assert_allclose(rotation_angle_deg(q, planar_quaternions(np.array([0.1, 0.3, 0.5]))),
                               np.degrees([0.1, 0.0, 1.0]), atol=1e-9)
    np.testing.assert_allclose(rotation_angle_deg(q, -q), 0.0, atol=1e-6)   # q and -q are one rotation
    ip, it = nearest_pairs(np.array([0, 10, 20]), np.array([1, 19, 50]), max_gap_ns=5)
    assert ip.tolist() == [0, 2] and it.tolist() == [0, 1]
    names = ["a", "b"]
    t = np.array([0, 10])
    pred = ArmatureTrack("armature", t, names, np.zeros((2, 2, 3)), np.tile(q[:2], (2, 1, 1)))
    truth = ArmatureTrack("truth/armature", t, names[::-1], np.ones((2, 2, 3)), np.tile(q[:2][::-1], (2, 1, 1)))
    pos, ang = bone_errors(pred, truth, ["b"], 0)
    np.testing.assert_allclose(pos, np.sqrt(3.0))
    np.testing.assert_allclose(ang, 0.0, atol=1e-6)


@pytest.fixture(scope="module")
def both_variants(tmp_path_factory) -> tuple[Path, Path, Path]:
    """A demo recording (the marker variant live), reprocessed with an end-to-end model (the holistic one)."""
    from softtwin.model.calibrate import CalibrationConfig, calibrate, write_model
    from softtwin.pipeline.model_setup import ensure_model
    from softtwin.sim.dataset import make_calibration_dataset

    tmp = tmp_path_factory.mktemp("variants")
    model, _card = ensure_model(PROFILE, tmp / "m.onnx", n=300, say=lambda _m: None)
    e2e = write_model(calibrate(make_calibration_dataset(PROFILE, n=300, seed=0),
                                CalibrationConfig(end_to_end=True, restarts=1, epochs=200)), tmp / "e2e.onnx")[0]
    demo = tmp / "demo.mcap"
    subprocess.run([sys.executable, "-m", "softtwin", "demo", "--duration", "4", "--mesh-vertices", "1000",
                    "--model", str(model), "-o", str(demo), "--no-multicast", "--no-camera",
                    "--listen", f"tcp/127.0.0.1:{free_port()}"], cwd=tmp, check=True, capture_output=True, timeout=180)
    out = tmp / "both.mcap"
    assert main(["reprocess", str(demo), "--model", str(e2e), "-o", str(out), "--mesh-vertices", "500",
                 "--no-progress"]) == 0
    return out, tmp, e2e


@pytest.mark.e2e  # the demo over Zenoh on loopback, then offline
def test_compare_scores_both_variants_side_by_side(both_variants, capsys):
    out, tmp, _e2e = both_variants
    capsys.readouterr()
    assert main(["compare", str(out), "-o", str(tmp / "report"), "--no-rrd", "--no-progress",
                 "--prediction", "markers", "--truth", "sim"]) == 0
    text = capsys.readouterr().out
    assert "variants" in text and MARKERS_VARIANT in text and HOLISTIC_VARIANT in text
    summary = json.loads((tmp / "report" / "summary.json").read_text())
    assert "<h2>Variants</h2>" in (tmp / "report" / "index.html").read_text()
    variants = {v["stream"]: v for v in summary["variants"]}
    assert set(variants) == {"armature", "reprocessed/armature"}
    assert variants["armature"]["label"] == MARKERS_VARIANT
    assert variants["reprocessed/armature"]["label"] == HOLISTIC_VARIANT
    for v in variants.values():
        assert v["marker_pairs"] > 100 and v["bone_pairs"] > 100
        assert 0 < v["markers"]["rmse"] < 5.0 and 0 < v["bone_position_mm"]["rmse"] < 5.0
        assert 0 < v["bone_orientation_deg"]["rmse"] < 20.0
        assert "base" not in v["bones"] and "tip" in v["bones"]
    # the marker variant's armature carries its markers: forward kinematics gives back about the same error
    live = summary["comparisons"][0]["markers"]["rmse"]
    assert abs(variants["armature"]["markers"]["rmse"] - live) < 0.5, (variants["armature"]["markers"], live)
    print("\n".join(line for line in text.splitlines() if "variant" in line or "armature" in line))


@pytest.mark.e2e  # the demo with the end-to-end model (the pose stage live) over Zenoh on loopback
def test_a_holistic_recording_is_compared_through_its_armature(both_variants, capsys):
    _out, tmp, e2e = both_variants
    demo = tmp / "demo-e2e.mcap"
    run = subprocess.run([sys.executable, "-m", "softtwin", "demo", "--duration", "3", "--mesh-vertices", "1000",
                          "--model", str(e2e), "-o", str(demo), "--no-multicast", "--no-camera",
                          "--listen", f"tcp/127.0.0.1:{free_port()}"], cwd=tmp, capture_output=True, text=True,
                         timeout=180)
    assert run.returncode == 0, run.stderr
    assert "pose " in run.stdout and "ffnn " not in run.stdout
    capsys.readouterr()
    assert main(["compare", str(demo), "-o", str(tmp / "report-e2e"), "--no-rrd", "--no-progress"]) == 0
    summary = json.loads((tmp / "report-e2e" / "summary.json").read_text())
    assert summary["prediction"] == "armature -> markers"
    assert 0 < summary["comparisons"][0]["markers"]["rmse"] < 5.0
    assert [v["label"] for v in summary["variants"]] == [HOLISTIC_VARIANT]
