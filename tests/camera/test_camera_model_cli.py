"""`softtwin camera model`: the virtual camera's model, or one from a calibration and a board image."""

from __future__ import annotations

import cv2
import numpy as np

from conftest import render_board, sim_calibration, sim_renderer
from softtwin.camera.model import CameraModel
from softtwin.cli.main import main
from st_helpers import run_softtwin


def test_model_cli(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = run_softtwin("camera", "model", "--sim", "-o", str(tmp_path / "sim.json"))
    assert r.returncode == 0, r.stderr
    sim = CameraModel.load(tmp_path / "sim.json")
    np.testing.assert_allclose(sim.tvec_mm, CameraModel.for_sim().tvec_mm)

    ren = sim_renderer((0.25, 0.3, 0.2), (-120.0, -60.0, 500.0))
    sim_calibration(ren.config).save(tmp_path / "calib.json")
    cv2.imwrite(str(tmp_path / "board.png"), render_board(ren))
    assert main(["camera", "model", "--calibration", str(tmp_path / "calib.json"), "--board-image",
                 str(tmp_path / "board.png"), "--base-in-board", "30,15,0", "-o", str(tmp_path / "rig.json")]) == 0
    rig = CameraModel.load(tmp_path / "rig.json")
    assert rig.origin == "board"
    px = ren.project(np.array([[30.0, 15.0], [90.0, 15.0]]))
    np.testing.assert_allclose(rig.pixels_to_base_mm(px)[:, :2], [[0, 0], [60, 0]], atol=0.3)

    for args, message in [
        (["--calibration", str(tmp_path / "calib.json"), "-o", "x.json"], "needs --board-image"),
        (["--calibration", str(tmp_path / "calib.json"), "--board-image", str(tmp_path / "board.png"),
          "--base-in-board", "1,2", "-o", "x.json"], "X_MM,Y_MM,ANGLE_RAD"),
        (["--calibration", str(tmp_path / "missing.json"), "--board-image", "b.png", "-o", "x.json"], "no such file"),
        (["--calibration", str(tmp_path / "board.png"), "--board-image", "b.png", "-o", "x.json"], "cannot read"),
        (["--calibration", str(tmp_path / "calib.json"), "--board-image", str(tmp_path / "calib.json"),
          "-o", "x.json"], "not a readable image"),
        (["--sim", "-o", str(tmp_path / "no" / "dir" / "x.json")], "cannot write"),
    ]:
        assert main(["camera", "model", *args]) == 2, args
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err, (args, err)
