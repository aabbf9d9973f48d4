"""`softtwin camera calibrate`: output, JSON file, and one-line errors with exit 2."""

from __future__ import annotations

import shutil

import cv2
import numpy as np
import pytest

from conftest import CALIB_DIR, real_images
from softtwin.camera.calibration import CameraCalibration
from softtwin.cli.main import main


def test_calibrate_real_images(tmp_path, capsys):
    images = real_images()
    out = tmp_path / "calib.json"
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((480, 640), 128, np.uint8))
    rc = main(["camera", "calibrate", *map(str, images), str(blank), "--board", "8x6", "--square-mm", "30",
               "-o", str(out)])
    text = capsys.readouterr().out
    assert rc == 0
    assert "overall RMS reprojection error" in text
    assert "used 14 of 15 images" in text
    assert "board not found in 1 image(s)" in text and "blank.png" in text
    for p in images:
        assert p.name in text
    cal = CameraCalibration.load(out)
    assert cal.rms_px < 1.0 and len(cal.per_image_rms_px) == 14


def test_calibrate_directory_json(capsys):
    real_images()
    import json
    assert main(["camera", "calibrate", str(CALIB_DIR), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["rms_px"] < 1.0 and d["not_found"] == []


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert err.startswith("softtwin: error: ") and "\n" not in err and "Traceback" not in err
    return err


def test_no_usable_images(tmp_path, capsys):
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((480, 640), 128, np.uint8))
    assert main(["camera", "calibrate", str(blank)]) == 2
    assert "no usable images" in _one_line_error(capsys)


def test_unreadable_and_missing_files(tmp_path, capsys):
    junk = tmp_path / "junk.png"
    junk.write_bytes(np.random.default_rng(0).integers(0, 256, 1000, dtype=np.uint8).tobytes())
    assert main(["camera", "calibrate", str(junk)]) == 2
    assert "not a readable image" in _one_line_error(capsys)
    assert main(["camera", "calibrate", str(tmp_path / "absent.png")]) == 2
    assert "no such file" in _one_line_error(capsys)
    assert main(["camera", "calibrate", str(tmp_path)]) == 2       # directory with no images
    _one_line_error(capsys)


def test_bad_board(tmp_path, capsys):
    img = tmp_path / "x.png"
    cv2.imwrite(str(img), np.zeros((10, 10), np.uint8))
    assert main(["camera", "calibrate", str(img), "--board", "8by6"]) == 2
    assert "bad board size" in _one_line_error(capsys)


def test_unwritable_output(tmp_path, capsys):
    images = real_images()
    d = tmp_path / "imgs"
    d.mkdir()
    for p in images[:4]:
        shutil.copy(p, d)
    assert main(["camera", "calibrate", str(d), "-o", str(tmp_path / "nodir" / "c.json")]) == 2
    assert "cannot write" in _one_line_error(capsys)


def test_sub_command_required(capsys):
    with pytest.raises(SystemExit) as e:
        main(["camera"])
    assert e.value.code == 2
