"""`rerun-loader-softtwin`: Rerun's external data loader, run by hand and by the real `rerun` binary."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from st_helpers import RERUN, rrd_rows

pytestmark = pytest.mark.skipif(RERUN is None, reason="the rerun CLI is not installed")

BIN = Path(sys.executable).parent
LOADER = BIN / "rerun-loader-softtwin"
NOT_MINE = 66


def _loader(*argv, timeout=120) -> subprocess.CompletedProcess:
    assert LOADER.is_file(), "the package installs the rerun-loader-softtwin console script"
    return subprocess.run([str(LOADER), *map(str, argv)], capture_output=True, timeout=timeout)


def _one_line(stderr: bytes) -> str:
    lines = [ln for ln in stderr.decode().splitlines() if ln.strip()]
    assert len(lines) == 1, lines
    assert "Traceback" not in lines[0]
    return lines[0]


def test_softtwin_mcap_becomes_rerun_data_with_the_blueprint(demo_recording, tmp_path):
    # the flags Rerun passes besides the path and the recording id are accepted and ignored
    p = _loader(demo_recording, "--application-id", "demo_mcap", "--recording-id", "rec_x",
                "--opened-recording-id", "rec_y", "--time_sequence", "frame=3")
    assert p.returncode == 0, p.stderr.decode()
    assert p.stdout[:4] == b"RRF2", p.stdout[:16]  # an .rrd stream
    rrd = tmp_path / "out.rrd"
    rrd.write_bytes(p.stdout)
    temporal, static, _columns = rrd_rows(rrd)
    for entity in ("/world/f1/markers", "/world/f1/truth/markers", "/world/f1/spline", "/world/f1/mesh",
                   "/camera/f1/image"):
        assert temporal[entity] > 0, entity
    assert "/viewport" in set(static) | set(temporal)  # the softtwin blueprint travels with it
    info = subprocess.run([RERUN, "rrd", "stats", str(rrd)], capture_output=True, text=True, timeout=60)
    assert info.returncode == 0


@pytest.mark.parametrize("kind", ["png", "other-mcap", "truncated", "missing"])
def test_other_files_are_not_mine(kind, demo_recording, tmp_path):
    if kind == "png":
        path = tmp_path / "picture.png"
        path.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(64))
        why = "not an MCAP file"
    elif kind == "other-mcap":
        from mcap.writer import Writer

        path = tmp_path / "other.mcap"
        with open(path, "wb") as f:
            w = Writer(f)
            w.start()
            sid = w.register_schema("x", "jsonschema", b"{}")
            w.add_message(w.register_channel("/other/topic", "json", sid), log_time=1, publish_time=1, data=b"{}")
            w.finish()
        why = "without softtwin streams"
    elif kind == "truncated":
        path = tmp_path / "cut.mcap"
        data = demo_recording.read_bytes()
        path.write_bytes(data[: len(data) // 2])
        why = "not a readable MCAP recording"
    else:
        path = tmp_path / "nothing.mcap"
        why = "not a file"
    p = _loader(path, "--recording-id", "rec_x")
    assert p.returncode == NOT_MINE, (p.returncode, p.stderr.decode())
    assert p.stdout == b""
    line = _one_line(p.stderr)
    assert line.startswith("rerun-loader-softtwin: ") and why in line, line


def test_real_rerun_runs_the_loader_on_a_session(demo_recording, tmp_path):
    """The `rerun` binary of the installed rerun-sdk, with the venv's bin on PATH, opens a session manifest
    through this loader (Rerun has no importer of its own for it) and saves what it got."""
    folder = tmp_path / "session"
    folder.mkdir()
    shutil.copy(demo_recording, folder / "demo-0000.mcap")
    manifest = folder / "demo.session.json"
    manifest.write_text(json.dumps({"files": ["demo-0000.mcap"]}))
    out = tmp_path / "via-rerun.rrd"
    env = dict(os.environ, PATH=f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}")
    from softtwin.bus.ports import free_port

    p = subprocess.run([RERUN, str(manifest), "--port", str(free_port()), "--save", str(out)], env=env,
                       capture_output=True, text=True, timeout=180)
    assert p.returncode == 0, p.stderr[-2000:]
    temporal, _static, _columns = rrd_rows(out)
    assert temporal["/world/f1/markers"] > 0 and temporal["/world/f1/mesh"] > 0, sorted(temporal)[:20]
