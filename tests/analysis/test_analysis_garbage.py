"""`softtwin analyze` on recordings it cannot analyse: clear one-line errors, no traceback."""

from __future__ import annotations

import numpy as np
from analysis_session import CHANNELS, PERIOD_NS, T0_NS, UNITS, write_session

from softtwin import keys
from softtwin.analysis.load import load_session
from softtwin.cli.main import main
from softtwin.msgs import SchemaRegistry, header
from softtwin.record.writer import Received, SessionWriter, WriterConfig
from st_helpers import run_softtwin


def _sensors(n: int, channels=CHANNELS, units=UNITS) -> list[dict]:
    t = np.arange(n) * 0.1
    values = {"board_time": t, "pressure": 0.5 + 0.5 * np.sin(t), "strain": 1.2 + 0.3 * np.sin(t - 0.3),
              "valve_duty": np.full(n, 0.3), "reference": np.full(n, 0.5)}
    return [{"header": header(T0_NS + i * PERIOD_NS, "station"), "source": "station:emulated", "sample_index": i,
             "channel_names": list(channels), "units": list(units),
             "values": np.array([values.get(c, np.zeros(n))[i] for c in channels])} for i in range(n)]


def _fails(capsys, *argv) -> str:
    assert main(["analyze", *map(str, argv)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("softtwin analyze: ") and "Traceback" not in err
    return err


def test_missing_unreadable_and_empty_files(tmp_path, capsys):
    assert "no such file" in _fails(capsys, tmp_path / "nope.mcap")
    text = tmp_path / "notes.mcap"
    text.write_text("this is not a recording\n" * 20)
    assert "not an MCAP file" in _fails(capsys, text)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    _fails(capsys, empty)
    (tmp_path / "folder").mkdir()
    assert "without .mcap" in _fails(capsys, tmp_path / "folder")


def test_truncated_recording(tmp_path, capsys):
    path = write_session(tmp_path / "whole.mcap", {"sensors/raw": _sensors(400)})
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    rc = main(["analyze", str(cut), "-o", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc in (0, 2) and "Traceback" not in err
    if rc == 2:
        assert err.startswith("softtwin analyze: ")


def test_recordings_that_are_not_station_sessions(tmp_path, capsys):
    only_camera = write_session(tmp_path / "cam.mcap", {"camera/radius": [
        {"header": header(T0_NS, "camera"), "source": "camera", "status": 2, "radius_mm": 0.0, "curvature_per_mm": 0.0,
         "residual_mm": 0.0, "point_count": 0, "centre_px": np.zeros(0)}]})
    assert "no sensors/raw" in _fails(capsys, only_camera)
    bellows = write_session(tmp_path / "bellows.mcap", {"sensors/raw": _sensors(50, ["s0.r", "s0.g"], ["count"] * 2)})
    err = _fails(capsys, bellows)
    assert "0 usable sensors/raw samples" in err and "without pressure and strain" in err
    short = write_session(tmp_path / "short.mcap", {"sensors/raw": _sensors(5)})
    assert "5 usable" in _fails(capsys, short)


def test_robot_choice(tmp_path, capsys):
    path = tmp_path / "two.mcap"
    reg = SchemaRegistry.default()
    writer = SessionWriter(WriterConfig(output=path, fsync=False), reg, "sid", {})
    for robot in ("flex1", "flex2"):
        for m in _sensors(30):
            t = m["header"]["stamp"]["sec"] * 1_000_000_000 + m["header"]["stamp"]["nanosec"]
            writer.write(Received(t, keys.data_key(robot, "sensors/raw"),
                                  reg.encode(keys.stream("sensors/raw").type_name, m),
                                  reg.zenoh_encoding(keys.stream("sensors/raw").type_name), None, t))
    writer.finish({})
    err = _fails(capsys, path)
    assert "several robots" in err and "--robot" in err
    assert "no sensors/raw" in _fails(capsys, path, "--robot", "flex9")
    _fails(capsys, path, "--robot", "Bad Robot!")
    assert main(["analyze", str(path), "--robot", "flex2", "-o", str(tmp_path / "out2")]) == 0
    out = capsys.readouterr().out
    assert "robot flex2" in out and "no camera/radius" in out


def test_undecodable_messages_are_counted_not_fatal(tmp_path):
    path = tmp_path / "bad.mcap"
    reg = SchemaRegistry.default()
    writer = SessionWriter(WriterConfig(output=path, fsync=False), reg, "sid", {})
    type_name = keys.stream("sensors/raw").type_name
    for i, m in enumerate(_sensors(40)):
        t = T0_NS + i * PERIOD_NS
        payload = reg.encode(type_name, m) if i % 10 else b"\x00\x01garbage"
        writer.write(Received(t, keys.data_key("flex1", "sensors/raw"), payload,
                              reg.zenoh_encoding(type_name), None, t))
    writer.finish({})
    data = load_session([path])
    assert len(data.t_ns) == 36 and data.skipped["undecodable sensors/raw"] == 4


def test_bad_arguments(tmp_path, capsys):
    path = write_session(tmp_path / "ok.mcap", {"sensors/raw": _sensors(60)})
    assert "odd" in _fails(capsys, path, "--window", "4")
    assert "positive" in _fails(capsys, path, "--sigmas", "0")
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert "not a folder" in _fails(capsys, path, "-o", blocker)
    p = run_softtwin("analyze", str(tmp_path / "missing.mcap"))
    assert p.returncode == 2 and "no such file" in p.stderr and "Traceback" not in p.stderr
