"""`softtwin train-lstm` on a recorded emulated session: the files, the card, the ONNX checks, the
exported step model against PyTorch, the live stage over the recording against the card's figures,
and the CLI's errors (no PyTorch, unusable recordings, bad settings)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import sm_helpers  # noqa: E402

from softtwin.cli.main import main  # noqa: E402

torch = pytest.importorskip("torch", reason="training needs the optional extra: pip install 'softtwin[train]'")


@pytest.fixture(scope="module")
def session_file(tmp_path_factory):
    sensors, radii, truths = sm_helpers.simulate(120.0, seed=5)
    return sm_helpers.write_session(tmp_path_factory.mktemp("sess") / "session.mcap", sensors, radii, truths)


@pytest.fixture(scope="module")
def trained(session_file, tmp_path_factory):
    out = tmp_path_factory.mktemp("model") / "state.onnx"
    code = main(["train-lstm", str(session_file), "-o", str(out), "--epochs", "8", "--seed", "1", "--no-progress"])
    assert code == 0
    return out


def test_files_card_and_onnx_checks(trained):
    import onnx

    folder = trained.parent
    names = sorted(p.name for p in folder.iterdir())
    assert names == ["state.card.json", "state.ffnn.onnx", "state.heldout.png", "state.hysteresis.png", "state.onnx",
                     "state.report.md"]
    for name in ("state.onnx", "state.ffnn.onnx"):
        model = onnx.load(folder / name)
        onnx.checker.check_model(model, full_check=True)
        assert model.opset_import[0].version == 17
    lstm = onnx.load(folder / "state.onnx")
    ins = {i.name: [d.dim_value for d in i.type.tensor_type.shape.dim] for i in lstm.graph.input}
    outs = {o.name: [d.dim_value for d in o.type.tensor_type.shape.dim] for o in lstm.graph.output}
    assert ins == {"x": [1, 2], "h": [1, 32], "c": [1, 32]}
    assert outs == {"curvature": [1, 1], "h_out": [1, 32], "c_out": [1, 32]}
    assert "LSTM" in {n.op_type for n in lstm.graph.node}
    card = json.loads((folder / "state.card.json").read_text())
    assert card["format"] == "softtwin.state-model-card/1" and card["model"] == "state.onnx"
    assert [i["name"] for i in card["inputs"]] == ["pressure", "strain"]
    assert card["data"]["usual_index_step"] == 100 and card["data"]["sample_period_s"] == pytest.approx(0.1)
    split = card["data"]["split"]
    assert split["train"]["end_s"] < split["validation"]["start_s"] < split["validation"]["end_s"] < \
        split["test"]["start_s"]
    assert card["verification"]["onnxruntime_vs_torch_max_abs_per_mm"] <= 1e-5
    for model in ("lstm", "ffnn"):
        e = card["held_out"][model]
        assert e["camera"]["n"] == split["test"]["targets"] and e["truth"]["n"] == split["test"]["samples"]
        assert 0 < e["camera"]["rmse_per_mm"] < 0.01, e  # curvature spans about 0.04 1/mm
        assert e["radius"]["n"] > 0
    assert card["training"]["settings"]["epochs"] == 8
    report = (folder / "state.report.md").read_text()
    assert "state.heldout.png" in report and "state.hysteresis.png" in report and "| LSTM |" in report


def test_the_live_stage_over_the_recording_gives_the_cards_held_out_error(trained, session_file):
    from softtwin.msgs import SchemaRegistry
    from softtwin.replay.timeline import Timeline
    from softtwin.statemodel.stage import StateConfig, StateCore

    card = json.loads((trained.parent / "state.card.json").read_text())
    test = card["data"]["split"]["test"]
    reg = SchemaRegistry.default()
    tl = Timeline([session_file])
    frames, cams = [], {}
    for s in tl.samples():
        if s.key.endswith("/sensors/raw"):
            frames.append(reg.decode("softtwin_msgs/msg/SensorFrame", s.payload))
        elif s.key.endswith("/camera/radius"):
            m = reg.decode("softtwin_msgs/msg/Curvature", s.payload)
            cams[(m["header"]["stamp"]["sec"], m["header"]["stamp"]["nanosec"])] = m
    tl.close()
    t0 = min(f["header"]["stamp"]["sec"] * 10**9 + f["header"]["stamp"]["nanosec"] for f in frames)
    core = StateCore(StateConfig(trained))
    err = []
    for f in frames:
        st = f["header"]["stamp"]
        t_s = (st["sec"] * 10**9 + st["nanosec"] - t0) / 1e9
        if t_s < test["start_s"] - 1e-6:
            continue  # the held-out block starts from a zero state, as in the card
        out = core.step(f)
        cam = cams.get((st["sec"], st["nanosec"]))
        if cam is not None and cam["status"] in (0, 2):
            err.append(out["curvature_per_mm"] - cam["curvature_per_mm"])
    rmse = float(np.sqrt(np.mean(np.square(err))))
    assert len(err) == test["targets"]
    assert rmse == pytest.approx(card["held_out"]["lstm"]["camera"]["rmse_per_mm"], rel=1e-4)


def test_export_matches_torch_with_state_carried_over_chunks():
    from softtwin.statemodel.dataset import series_from_messages
    from softtwin.statemodel.export import export_lstm
    from softtwin.statemodel.runtime import StateModelRuntime
    from softtwin.statemodel.split import split_by_time
    from softtwin.statemodel.train import TrainConfig, train_models

    sensors, radii, truths = sm_helpers.simulate(60.0, seed=9)
    split = split_by_time([series_from_messages("s", sensors, radii, truths)])
    res = train_models(split, TrainConfig(epochs=2, hidden=12))
    rt = StateModelRuntime(export_lstm(torch, res.lstm, res.normaliser, {"usual_index_step": 100}))
    x = np.concatenate([p.inputs for p in split.train.pieces])[:150]
    z = torch.from_numpy(res.normaliser.inputs(x).astype(np.float32))[None]
    with torch.no_grad():  # PyTorch in three chunks, the state handed over by hand
        y1, st = res.lstm(z[:, :40])
        y2, st = res.lstm(z[:, 40:41], st)
        y3, _ = res.lstm(z[:, 41:], st)
    ref = torch.cat([y1, y2, y3], dim=1)[0].numpy() * res.normaliser.target_std + res.normaliser.target_mean
    got = rt.run_sequence(x)
    assert np.max(np.abs(got - ref)) < 1e-5
    assert np.std(ref) > 1e-4


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "softtwin", "train-lstm", *args], capture_output=True, text=True,
                          timeout=120, env=dict(os.environ))


def test_without_torch_the_cli_says_how_to_install_it(session_file, tmp_path):
    code = ("import sys; sys.modules['torch'] = None\n"  # an import of torch now fails as if not installed
            "from softtwin.cli.main import main\n"
            f"sys.exit(main(['train-lstm', {str(session_file)!r}, '-o', {str(tmp_path / 's.onnx')!r}]))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    assert "pip install 'softtwin[train]'" in r.stderr and "torch==2.13.0" in r.stderr
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "s.onnx").exists()


def test_unusable_inputs_and_settings_are_clear_errors(tmp_path, capsys):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"\x89MCAP? no" * 50)
    sensors, radii, truths = sm_helpers.simulate(12.0, seed=3)
    short = sm_helpers.write_session(tmp_path / "short.mcap", sensors, radii, truths)
    no_cam = sm_helpers.write_session(tmp_path / "nocam.mcap", sensors, [], truths)
    out = tmp_path / "m.onnx"
    folder = tmp_path / "dir.onnx"
    folder.mkdir()
    cases = [
        ([str(tmp_path / "missing.mcap"), "-o", str(out)], "no such file"),
        ([str(junk), "-o", str(out)], "MCAP"),
        ([str(no_cam), "-o", str(out)], "no camera/radius"),
        ([str(short), "-o", str(out)], "too few samples"),
        ([str(short), "-o", str(out), "--epochs", "0"], "--epochs"),
        ([str(short), "-o", str(out), "--window", "1"], "--window"),
        ([str(short), "-o", str(folder)], "is a folder"),
        ([str(short), "-o", str(tmp_path / "m.txt")], ".onnx"),
        ([str(short), "-o", str(out), "--robot", "Bad Id"], "robot"),
    ]
    for args, expected in cases:
        assert main(["train-lstm", *args, "--no-progress"]) == 2, args
        err = capsys.readouterr().err
        assert "softtwin: error:" in err and expected in err, (args, err)
        assert "Traceback" not in err
    assert not out.exists()
    r = _cli("--help")
    assert r.returncode == 0 and "--epochs" in r.stdout and "--window" in r.stdout
