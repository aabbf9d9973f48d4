import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from softtwin.cli.main import main

FOOTAGE = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "softgripper-2018" / "footage"


def _synthetic(path: Path) -> np.ndarray:
    img = np.full((240, 320, 3), 220, np.uint8)
    centres = [(40.0 + 40 * k, 120.0 + 10 * np.sin(k)) for k in range(6)]
    for x, y in centres:
        cv2.circle(img, (int(round(x * 16)), int(round(y * 16))), 8 * 16, (40, 45, 215), -1, cv2.LINE_AA, shift=4)
    cv2.imwrite(str(path), img)
    return np.asarray(centres)


def test_cli_json_form(tmp_path, capsys):
    p = tmp_path / "frame.png"
    truth = _synthetic(p)
    assert main(["footage", "markers", str(p), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert list(out) == [str(p)]
    assert list(out[str(p)]) == ["markers_px"]
    pts = np.asarray(out[str(p)]["markers_px"])
    assert pts.shape == (6, 2)
    assert np.abs(pts - truth).max() < 0.5


def test_cli_text_form(tmp_path, capsys):
    p = tmp_path / "frame.png"
    _synthetic(p)
    assert main(["footage", "markers", str(p)]) == 0
    assert "6 markers" in capsys.readouterr().out


@pytest.mark.parametrize("content", [None, b"", b"not an image at all"], ids=["missing", "empty", "text"])
def test_cli_unreadable_is_one_line_exit_2(tmp_path, capsys, content):
    p = tmp_path / "bad.png"
    if content is not None:
        p.write_bytes(content)
    good = tmp_path / "good.png"
    _synthetic(good)
    assert main(["footage", "markers", str(p), str(good), "--json"]) == 2
    cap = capsys.readouterr()
    err = cap.err.strip().splitlines()
    assert len(err) == 1 and str(p) in err[0] and "Traceback" not in cap.err
    assert list(json.loads(cap.out)) == [str(good)]   # the good image is still reported


@pytest.mark.skipif(not FOOTAGE.is_dir(), reason=f"real footage not available at {FOOTAGE}")
def test_cli_on_real_footage(capsys):
    names = [str(FOOTAGE / n) for n in ("marker_demo.png", "marker_demo_4.jpg")]
    assert main(["footage", "markers", *names, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [len(out[n]["markers_px"]) for n in names] == [8, 8]


def test_bench_figures():
    from softtwin_bench.footage import format_footage_bench, run_footage_bench

    r = run_footage_bench(seconds=0.1, rounds=2)
    for key in ("640x480", "1280x720"):
        assert r[key]["fps"] > 0 and r[key]["markers_per_frame"] == 6.0
        assert len(r[key]["rounds_fps"]) == 2 and r[key]["bare_fps"] > 0 and r[key]["ratio_to_bare"] > 0
    assert r["original_cpp_fps"] == [11.0, 18.0] and "load_average_end" in r
    assert "ours/bare" in format_footage_bench(r)
