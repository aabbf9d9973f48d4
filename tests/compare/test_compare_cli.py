"""`softtwin compare` on a real demo recording: the trained model against the virtual truth,
the shuffled-input control clearly worse, the report files, and garbage inputs."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from softtwin.bus.ports import free_port
from softtwin.cli.main import main
from st_helpers import RERUN, rrd_rows


@pytest.fixture(scope="module")
def demo_recording(tmp_path_factory) -> Path:
    from softtwin.pipeline.model_setup import ensure_model
    from softtwin.profiles import load_profile

    tmp = tmp_path_factory.mktemp("compare")
    model, _card = ensure_model(load_profile("bellows-finger"), tmp / "m.onnx", n=300, say=lambda _m: None)
    out = tmp / "demo.mcap"
    subprocess.run([sys.executable, "-m", "softtwin", "demo", "--duration", "4", "--mesh-vertices", "1000",
                    "--model", str(model), "-o", str(out), "--no-multicast", "--no-camera",
                    "--listen", f"tcp/127.0.0.1:{free_port()}"], cwd=tmp, check=True, capture_output=True, timeout=180)
    return out


def copy_without(src: Path, dst: Path, drop: tuple[str, ...]) -> Path:
    """The recording minus the channels whose topic contains one of `drop`."""
    with open(src, "rb") as f, open(dst, "wb") as g:
        reader = make_reader(f)
        summary = reader.get_summary()
        w = Writer(g)
        w.start()
        schema_ids, channel_ids = {}, {}
        for cid, ch in summary.channels.items():
            if any(d in ch.topic for d in drop):
                continue
            sc = summary.schemas.get(ch.schema_id)
            if sc is not None and sc.id not in schema_ids:
                schema_ids[sc.id] = w.register_schema(sc.name, sc.encoding, sc.data)
            channel_ids[cid] = w.register_channel(ch.topic, ch.message_encoding, schema_ids.get(ch.schema_id, 0),
                                                  dict(ch.metadata))
        for md in reader.iter_metadata():
            w.add_metadata(md.name, dict(md.metadata))
        for _s, ch, m in reader.iter_messages(log_time_order=False):
            if ch.id in channel_ids:
                w.add_message(channel_ids[ch.id], m.log_time, m.data, m.publish_time, m.sequence)
        w.finish()
    return dst


def test_demo_recording_against_virtual_truth_and_shuffled_control(demo_recording, tmp_path, capsys):
    report = tmp_path / "report"
    assert main(["compare", str(demo_recording), "--shuffled-control", "-o", str(report), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "markers vs truth/markers" in out and "control: shuffled inputs" in out
    summary = json.loads((report / "summary.json").read_text())
    main_c, control = summary["comparisons"]
    assert main_c["pairs"] > 100 and summary["truth"] == "truth/markers"   # 4 s at 100 Hz, fewer on a loaded machine
    assert main_c["markers"]["rmse"] < 2.0, main_c["markers"]
    assert control["markers"]["rmse"] > 5 * main_c["markers"]["rmse"]
    assert control["tip"]["rmse"] > 5 * main_c["tip"]["rmse"]
    assert control["curve_mean"]["mean"] > 5 * main_c["curve_mean"]["mean"]
    assert "discriminates a wrong model" in summary["verdict"]
    for name in ("index.html", "errors.csv", "summary.csv", "errors_over_time.png", "per_marker.png",
                 "tip_trajectory.png", "curve_distance.png", "compare.rrd"):
        assert (report / name).stat().st_size > 0, name
    page = (report / "index.html").read_text()
    assert summary["verdict"].split(";")[0] in page and "errors_over_time.png" in page
    rows = (report / "errors.csv").read_text().splitlines()
    assert rows[0].startswith("comparison,stamp_ns,t_s,marker_0_mm")
    assert len(rows) == 1 + main_c["pairs"] + control["pairs"]


@pytest.mark.skipif(RERUN is None, reason="the rerun CLI is not installed")
def test_errors_are_logged_for_rerun(demo_recording, tmp_path):
    report = tmp_path / "r"
    assert main(["compare", str(demo_recording), "-o", str(report), "--no-progress"]) == 0
    temporal, static, _cols = rrd_rows(report / "compare.rrd")
    summary = json.loads((report / "summary.json").read_text())
    n = summary["comparisons"][0]["pairs"]
    for name in ("markers", "tip", "curve_mean", "curve_max"):
        entity = f"/signals/error/f1/compare/reconstruction/{name}"
        assert temporal[entity] == n, (entity, temporal)
        assert static[entity] >= 1
    # the session id is the Rerun recording id: opened beside `softtwin view --save`'s .rrd, they merge
    from softtwin.replay.timeline import Timeline

    session_id = Timeline([demo_recording]).session_metadata()["session_id"]
    view_rrd = tmp_path / "view.rrd"
    assert main(["view", str(demo_recording), "--save", str(view_rrd), "--no-progress"]) == 0
    for path in (report / "compare.rrd", view_rrd):
        printed = subprocess.run([RERUN, "rrd", "print", str(path)], capture_output=True, text=True, timeout=60).stdout
        assert f'"{session_id}"' in printed, path


def test_recording_without_truth_gives_a_partial_report(demo_recording, tmp_path, capsys):
    bare = copy_without(demo_recording, tmp_path / "bare.mcap", ("truth/",))
    report = tmp_path / "report"
    assert main(["compare", str(bare), "-o", str(report), "--no-progress"]) == 1
    out = capsys.readouterr().out
    assert "no truth stream" in out
    summary = json.loads((report / "summary.json").read_text())
    assert summary["comparisons"] == [] and summary["verdict"].startswith("no comparison")
    assert "no truth stream" in (report / "index.html").read_text()


def test_without_spline_the_curve_uses_the_predicted_markers(demo_recording, tmp_path):
    bare = copy_without(demo_recording, tmp_path / "nospline.mcap", ("/spline",))
    report = tmp_path / "report"
    assert main(["compare", str(bare), "-o", str(report), "--no-progress", "--no-rrd"]) == 0
    summary = json.loads((report / "summary.json").read_text())
    assert any("no spline recorded" in n for n in summary["notes"])
    assert summary["comparisons"][0]["curve_mean"]["n"] > 0


@pytest.mark.parametrize("content,expect", [
    (b"", "not"), (b"not an mcap file at all" * 10, "not"), (b"\x89MCAP0\r\n" + b"\x00" * 50, "recover"),
])
def test_garbage_files_are_refused_clearly(tmp_path, capsys, content, expect):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(content)
    assert main(["compare", str(bad), "-o", str(tmp_path / "rep")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("softtwin compare:") and expect in err and "Traceback" not in err


def test_truncated_recording_says_recover(demo_recording, tmp_path, capsys):
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(demo_recording.read_bytes()[: demo_recording.stat().st_size // 2])
    assert main(["compare", str(cut), "-o", str(tmp_path / "rep")]) == 2
    assert "softtwin recover" in capsys.readouterr().err


@pytest.mark.parametrize("args,expect", [
    (["--robot", "../etc"], "invalid"), (["--robot", "nobody"], "not in this recording"),
    (["--video-offset", "1.0"], "need --video"), (["--truth", "video"], "needs --video"),
    (["--truth", "footage"], "no footage/markers_mm"),
])
def test_bad_options(demo_recording, tmp_path, capsys, args, expect):
    rc = main(["compare", str(demo_recording), "-o", str(tmp_path / "rep"), "--no-progress", *args])
    captured = capsys.readouterr()
    assert rc in (1, 2)
    assert expect in captured.err + captured.out


def test_missing_file(tmp_path, capsys):
    assert main(["compare", str(tmp_path / "nope.mcap")]) == 2
    assert "no such file" in capsys.readouterr().err
