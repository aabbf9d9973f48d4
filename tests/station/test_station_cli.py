"""`softtwin session` from the command line: a real run, and clear errors without tracebacks."""

import json

import pytest
from mcap.reader import make_reader

from softtwin.cli.main import main
from st_helpers import bus_flags, run_softtwin


def test_session_command_records_and_reports(tmp_path):
    out = tmp_path / "run.mcap"
    p = run_softtwin("session", "--duration", "2", "--inputs", "steps", "--step-hold", "0.5", "--timeout", "0.09",
                     "-o", str(out), "--json", *bus_flags())
    assert p.returncode == 0, p.stderr
    summary = json.loads(p.stdout)
    assert summary["ended"] == "duration" and summary["requests"] + summary["skipped_ticks"] == 20
    assert summary["samples"] >= 1
    assert summary["recording"]["files"] == [str(out)]
    assert "Traceback" not in p.stderr and "recording to" in p.stderr
    with open(out, "rb") as f:
        topics = {c.topic for c in make_reader(f).get_summary().channels.values()}
    assert "softtwin/flex1/sensors/raw" in topics and "softtwin/flex1/camera/radius" in topics


def test_hung_board_exits_1_with_the_file_finalized(tmp_path):
    out = tmp_path / "hung.mcap"
    p = run_softtwin("session", "--duration", "60", "--camera", "none", "--emulator-hang-after", "0.5",
                     "--max-failures", "3", "--timeout", "0.05", "-o", str(out), *bus_flags())
    assert p.returncode == 1
    assert "stopped answering" in p.stderr and "finalized" in p.stderr and "Traceback" not in p.stderr
    assert "station errors: timeout=" in p.stdout
    with open(out, "rb") as f:
        assert make_reader(f).get_summary() is not None


@pytest.mark.parametrize("args, message", [
    (["--profile", "no-such-profile"], "no-such-profile"),
    (["--profile", "bellows-finger", "--configurations", "0"], "--configurations must be"),
    (["--profile", "bellows-finger", "--angles", "0-200"], "within 0-120"),
    (["--profile", "bellows-finger", "--pressures", "30-90"], "within 55-90"),
    (["--profile", "bellows-finger", "--camera", "none"], "needs a camera"),
    (["--duration", "-1"], "--duration"),
    (["--camera", "webcam"], "--camera must be sim, device:N or none"),
    (["--camera", "device:x"], "device number"),
    (["--port", "/dev/ttyNOPE", "--camera", "sim"], "renders the emulated finger"),
    (["--port", "/dev/ttyNOPE", "--camera", "none", "--emulator-fault-rate", "0.5"], "emulated station"),
    (["--max-bar", "-1"], "low_bar < high_bar"),
    (["--camera-model", "/nonexistent.json", "--camera", "none"], "no such file"),
    (["--robot", "Bad Robot!", "--camera", "none"], "robot id"),
    (["--mode", "client", "--no-multicast"], "client needs"),
])
def test_bad_arguments_give_one_clear_line(tmp_path, capsys, args, message):
    """In-process: every argument error is found before the bus, the station or a signal handler is touched."""
    code = main(["session", "--duration", "1", "-o", str(tmp_path / "x.mcap"), *args])
    err = capsys.readouterr().err
    assert code == 2 and message in err and err.startswith("softtwin: error:"), err
    assert not (tmp_path / "x.mcap").exists()


def test_existing_output_is_not_overwritten(tmp_path, capsys):
    out = tmp_path / "exists.mcap"
    out.write_bytes(b"keep me")
    assert main(["session", "--duration", "1", "--camera", "none", "-o", str(out)]) == 2
    assert "already exists" in capsys.readouterr().err
    assert out.read_bytes() == b"keep me"


def test_a_missing_port_is_a_clear_error_before_anything_is_recorded(tmp_path):
    out = tmp_path / "noport.mcap"
    p = run_softtwin("session", "--duration", "30", "--camera", "none", "--port", str(tmp_path / "ttyNOPE"),
                     "-o", str(out), *bus_flags(), timeout=60)
    assert p.returncode == 2 and "cannot open" in p.stderr and "ttyNOPE" in p.stderr, p.stderr
    assert "Traceback" not in p.stderr
    assert not out.exists() and not (tmp_path / "noport.mcap.active").exists()


def test_a_missing_camera_device_is_a_clear_error(tmp_path):
    out = tmp_path / "cam.mcap"
    p = run_softtwin("session", "--duration", "5", "--camera", "device:97", "-o", str(out), *bus_flags(), timeout=60)
    assert p.returncode == 2, (p.stdout, p.stderr)
    assert "no such camera device 97" in p.stderr and "Traceback" not in p.stderr
    assert not out.exists() and not (tmp_path / "cam.mcap.active").exists()
