"""The demo's calibration loop, small: two sessions on the virtual rig, three models, each compared on the
evaluation session against its footage and against the virtual truth; the camera modelled as a lab does."""

from __future__ import annotations

import math

import pytest

from softtwin.bus.ports import free_port
from softtwin.bus.session import BusConfig
from softtwin.compare.run import score_recording
from softtwin.pipeline.demo_loop import MODELS, LoopConfig, format_loop, run_loop
from softtwin.profiles import load_profile

pytestmark = pytest.mark.e2e


def test_loop_trains_on_footage_and_evaluates_on_unseen_obstacles(tmp_path):
    loop = LoopConfig(folder=tmp_path / "loop", calibration_configurations=10, evaluation_configurations=3,
                      epochs=20, restarts=1)
    bus = BusConfig(listen=(f"tcp/127.0.0.1:{free_port()}",), multicast=False)
    said = []
    s = run_loop(load_profile("bellows-finger"), "f1", loop, bus, {"command": "test"}, score=score_recording,
                 say=said.append)
    assert [m.split(":")[0] for m in said if m.startswith("demo ")] == [f"demo {i}/5" for i in range(0, 6)]
    assert s["calibration_session"]["configurations"]["done"] == 10
    assert s["evaluation_session"]["configurations"]["done"] == 3
    assert s["labels"]["footage"]["kept"] > 0 and s["labels"]["truth"]["kept"] >= s["labels"]["footage"]["kept"]
    for name, _label in MODELS:
        e = s["evaluation"][name]
        for truth in ("vs_footage", "vs_truth"):
            assert e[truth]["pairs"] > 0 and math.isfinite(e[truth]["marker_rmse_mm"]), (name, truth, e)
        assert s["models"][name]["split"] == "blocks"
    for f in ("calibration.mcap", "evaluation.mcap", "calibration-footage.npz", "calibration-truth.npz",
              "model-footage.onnx", "model-truth.onnx", "model-ridge.onnx", "evaluation-ridge.mcap",
              "model-neighbours.onnx", "evaluation-neighbours.mcap", "camera-model.json", "camera/plane.png"):
        assert (loop.folder / f).is_file(), f
    text = "\n".join(format_loop(s))
    assert "ridge, footage labels" in text and "nearest neighbours, footage labels" in text
    assert "virtual truth" in text and "too fast" in text and "the lab's model" in text
    assert 0 < s["camera"]["calibration_rms_px"] < 0.5 and s["camera"]["marker_error_mm"]["max"] < 0.1
    truth = s["evaluation"]["footage"]["vs_truth"]
    assert math.isfinite(truth["bone_orientation_rmse_deg"]) and math.isfinite(truth["curve_mean_mm"])
    assert truth["bins"] and set(truth["bins"]) <= {"free", "load", "contact", "extreme"}
    assert sum(b["n"] for k, b in truth["bins"].items() if k != "extreme") == truth["pairs"]
    assert "by difficulty" in text
    with pytest.raises(ValueError, match="already exists"):
        run_loop(load_profile("bellows-finger"), "f1", loop, bus, {}, score=score_recording, say=said.append)


def test_evaluation_obstacles_must_be_unseen(tmp_path):
    with pytest.raises(ValueError, match="never used"):
        LoopConfig(folder=tmp_path, calibration_angles=((0, 120),), evaluation_angles=((40, 50),))
