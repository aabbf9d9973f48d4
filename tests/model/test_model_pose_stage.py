"""The pose stage: the end-to-end network (sensors -> free pose parameters) straight to the armature."""

from __future__ import annotations

import json

import numpy as np
import onnx
import pytest

from softtwin import msgs
from softtwin.bus.ports import free_port
from softtwin.cli.main import main
from softtwin.model.calibrate import CalibrationConfig, calibrate, write_model
from softtwin.model.ffnn_stage import FfnnCore
from softtwin.model.onnx_export import model_metadata
from softtwin.model.outputs import ModelOutputs
from softtwin.model.pose_stage import PoseCore, bend_to_angle_matrix
from softtwin.model.runtime import ModelLoadError
from softtwin.pipeline.runner import stages_for_model
from softtwin.profiles import load_profile
from softtwin.sim.dataset import make_calibration_dataset
from softtwin.sim.kinematics import BendConfig, Kinematics

PROFILE = load_profile("bellows-finger")


@pytest.fixture(scope="module")
def e2e(tmp_path_factory):
    """A small end-to-end model trained on the virtual actuator, and held-out samples."""
    work = tmp_path_factory.mktemp("e2e")
    result = calibrate(make_calibration_dataset(PROFILE, n=300, seed=0),
                       CalibrationConfig(end_to_end=True, restarts=1, epochs=200))
    path, _card = write_model(result, work / "e2e.onnx")
    return path, make_calibration_dataset(PROFILE, n=60, seed=5)


def _frame(values, t_ns=1_760_000_000_000_000_123):
    return {"header": msgs.header(t_ns, "board0"), "source": "sim", "sample_index": 0,
            "channel_names": list(PROFILE.sensors.channel_names), "units": ["count"] * 16,
            "values": np.asarray(values, dtype=np.float64)}


def test_bends_to_bone_angles_and_forward_kinematics_match_the_virtual_actuator(e2e):
    core = PoseCore(PROFILE, model_path=e2e[0])
    bends = np.array([0.3, 0.1, 0.42, 0.05, 0.2])
    np.testing.assert_allclose(core.free_parameters(bends), [0.0, *np.cumsum(bends)], atol=1e-15)
    positions, _q = core.shape.pose_from_free(core.free_parameters(bends))
    rest_s = np.array([b.rest_s_mm for b in PROFILE.bones])
    truth, _ = Kinematics(PROFILE, BendConfig(model="arcs")).positions_at(bends, rest_s)  # one arc per bellow
    np.testing.assert_allclose(positions[:, :2], truth[0], atol=1e-9)
    w = bend_to_angle_matrix([15.0, 23.5, 100.0], 15.0, 17.0, 5)      # halfway into bellow 1 counts half its bend
    np.testing.assert_allclose(w, [[0, 0, 0, 0, 0], [0.5, 0, 0, 0, 0], [1, 1, 1, 1, 1]])


def test_step_publishes_an_armature_close_to_the_truth(e2e):
    path, held_out = e2e
    meta = model_metadata(onnx.load(path))
    assert meta["softtwin.output.kind"] == "pose" and meta["softtwin.output.pose_convention"] == "bellow_bend_rad"
    core = PoseCore(PROFILE, model_path=path)
    reg = msgs.SchemaRegistry.default()
    rest_s = np.array([b.rest_s_mm for b in PROFILE.bones])
    truth, _ = Kinematics(PROFILE).positions_at(held_out.pose_targets, rest_s)
    errors = []
    for i, x in enumerate(held_out.inputs):
        frame = reg.decode(msgs.SENSOR_FRAME, reg.encode(msgs.SENSOR_FRAME, _frame(x)))
        out = core.step(frame)
        assert out["header"]["stamp"] == frame["header"]["stamp"]
        back = reg.decode(msgs.ARMATURE_POSE, reg.encode(msgs.ARMATURE_POSE, out))
        assert list(back["bone_names"]) == PROFILE.bone_names
        pos = np.asarray(back["positions_mm"]).reshape(-1, 3)
        errors.append(np.linalg.norm(pos[:, :2] - truth[i], axis=1))
    rmse = float(np.sqrt(np.mean(np.square(errors))))
    assert rmse < 3.0, rmse                                  # mm; a briefly trained 16-10-5 network
    assert core.counters.out == len(held_out)


def test_models_go_to_their_own_stage(e2e, tmp_path):
    path, _ = e2e
    with pytest.raises(ModelLoadError, match="pose stage"):
        FfnnCore(PROFILE, model_path=path)
    markers = write_model(calibrate(make_calibration_dataset(PROFILE, n=60, seed=1),
                                    CalibrationConfig(restarts=1, epochs=5)), tmp_path / "m.onnx")[0]
    with pytest.raises(ModelLoadError, match="ffnn stage"):
        PoseCore(PROFILE, model_path=markers)
    assert ModelOutputs.from_metadata(model_metadata(onnx.load(markers))) == ModelOutputs()


def test_stages_for_model():
    assert stages_for_model(("ffnn", "shape", "skin", "footage"), "pose") == ("pose", "skin", "footage")
    assert stages_for_model(("ffnn",), "pose") == ("pose",)
    assert stages_for_model(("ffnn", "shape", "skin"), "markers") == ("ffnn", "shape", "skin")
    assert stages_for_model(("shape", "skin"), "pose") == ("shape", "skin")


@pytest.mark.e2e  # softtwin run over Zenoh on loopback
def test_run_picks_the_pose_stage_from_the_model(e2e, capsys):
    path, _ = e2e
    code = main(["run", "--model", str(path), "--duration", "1.5", "--rate", "50", "--stages", "ffnn,shape,skin",
                 "--mesh-vertices", "500", "--no-multicast", "--listen", f"tcp/127.0.0.1:{free_port()}"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    summary = json.loads(captured.out.strip().splitlines()[-1])
    assert "ffnn" not in summary and "shape" not in summary
    assert summary["pose"]["out"] > 0 and summary["skin"]["in"] > 0
    assert "stages pose, skin" in captured.err


@pytest.mark.e2e  # one stage process over Zenoh on loopback
def test_stage_ffnn_given_an_end_to_end_model_runs_the_pose_stage(e2e, capsys):
    path, _ = e2e
    code = main(["stage", "ffnn", "--model", str(path), "--duration", "0.5", "--no-multicast",
                 "--listen", f"tcp/127.0.0.1:{free_port()}"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "the model is end-to-end: runs as pose" in captured.err
    assert set(json.loads(captured.out.strip().splitlines()[-1])) == {"pose"}
