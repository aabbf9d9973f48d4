"""`softtwin view --live`: a real pipeline process and a viewer process over Zenoh on loopback.

The viewer starts after the pipeline (a late joiner): the mesh topology reaches it only through
the latched publisher's queryable. The .rrd is read back with Rerun's own reader.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import threading
import time
from pathlib import Path

import pytest
from test_view import RERUN, rrd_rows

from softtwin.bus.ports import free_port
from st_helpers import softtwin_cmd

pytestmark = pytest.mark.skipif(RERUN is None, reason="the rerun CLI is not installed")
ROBOT = f"vl{os.getpid() % 100000}"


def _wait_line(proc: subprocess.Popen, needle: str, timeout_s: float) -> list[str]:
    """Read the process's stderr until a line contains `needle`; returns the lines read."""
    lines: list[str] = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line:
            if proc.poll() is not None:
                break
            continue
        lines.append(line)
        if needle in line:
            return lines
    raise AssertionError(f"no {needle!r} from {proc.args[3:5]} (exit {proc.poll()}): {''.join(lines)[-2000:]}")


def _stop(proc: subprocess.Popen, timeout_s: float = 30) -> tuple[str, str]:
    proc.send_signal(signal.SIGINT)
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        raise AssertionError(f"{proc.args[3:5]} did not end on SIGINT: {err[-2000:]}")
    return out, err


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory):
    """`softtwin run` on the virtual actuator (camera on, small mesh), its listen endpoint."""
    from softtwin.pipeline.model_setup import ensure_model
    from softtwin.profiles import load_profile

    tmp = tmp_path_factory.mktemp("live")
    model, _ = ensure_model(load_profile("bellows-finger"), tmp / "m.onnx", n=200, say=lambda _m: None)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.Popen(softtwin_cmd("run", "--model", str(model), "--robot", ROBOT, "--mesh-vertices", "2000",
                                         "--camera-fps", "10", "--no-multicast", "--listen", endpoint),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp)
    try:
        _wait_line(proc, "Ctrl-C", 90)
        threading.Thread(target=proc.stderr.read, daemon=True).start()  # a full pipe would stall the pipeline
        time.sleep(1.0)  # the topology was published long before the viewer exists
        yield endpoint
    finally:
        proc.send_signal(signal.SIGINT)  # its stderr is read by the thread above: wait, not communicate
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _viewer(*args: str) -> subprocess.Popen:
    return subprocess.Popen(softtwin_cmd("view", "--live", "--no-multicast", *args),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_live_save_late_viewer_gets_everything(pipeline, tmp_path):
    rrd = tmp_path / "live.rrd"
    view = _viewer("--robot", ROBOT, "--save", str(rrd), "--connect", pipeline,
                   "--listen", f"tcp/127.0.0.1:{free_port()}")
    _wait_line(view, "Ctrl-C to stop", 60)
    time.sleep(4.0)
    out, err = _stop(view)
    assert view.returncode == 0, err
    assert "Traceback" not in err
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["topology_robots"] == [ROBOT], summary
    assert summary["undecodable"] == 0 and summary["mesh_logged"] > 0, summary
    temporal, static, columns = rrd_rows(rrd)
    r = ROBOT
    for entity in (f"/world/{r}/mesh", f"/world/{r}/markers", f"/world/{r}/truth/markers", f"/world/{r}/spline",
                   f"/world/{r}/armature/joints", f"/world/{r}/armature/bones", f"/signals/sensors/{r}",
                   f"/camera/{r}/image", f"/signals/error/{r}/markers", f"/signals/diag/{r}/ffnn/latency_us"):
        assert temporal[entity] > 0, (entity, sorted(temporal))
    assert temporal[f"/world/{r}/mesh"] == summary["mesh_logged"]
    # topology static (triangles once), vertex positions per frame
    assert static[f"/world/{r}/mesh"] >= 1
    assert "Mesh3D:triangle_indices" in columns[f"/world/{r}/mesh"]
    assert "EncodedImage:blob" in columns[f"/camera/{r}/image"]
    assert "/viewport" in set(static) | set(temporal)


def test_live_mesh_decimated_to_max_hz(pipeline, tmp_path):
    view = _viewer("--robot", ROBOT, "--save", str(tmp_path / "d.rrd"), "--max-mesh-hz", "5",
                   "--connect", pipeline, "--listen", f"tcp/127.0.0.1:{free_port()}")
    _wait_line(view, "Ctrl-C to stop", 60)
    time.sleep(3.0)
    out, err = _stop(view)
    assert view.returncode == 0, err
    s = json.loads(out.strip().splitlines()[-1])
    assert s["mesh_decimated"] > 0 and s["mesh_logged"] > 0, s
    assert s["mesh_decimated"] > s["mesh_logged"], s  # 25 Hz in, at most 5 Hz logged


def _listening_addresses(port: int) -> set[str]:
    """Local addresses with a listening TCP socket on `port` (from /proc/net/tcp and tcp6)."""
    found = set()
    for name in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            rows = Path(name).read_text().splitlines()[1:]
        except OSError:
            continue
        for row in rows:
            cols = row.split()
            addr, p = cols[1].rsplit(":", 1)
            if int(p, 16) == port and cols[3] == "0A":
                found.add(addr)
    return found


def _url_ports(lines: list[str]) -> tuple[int, int, str]:
    import re

    m = re.search(r"web viewer at (http://127\.0\.0\.1:(\d+)/\S*).*rerun\+http://127\.0\.0\.1:(\d+)/proxy",
                  "".join(lines))
    assert m, lines
    return int(m.group(2)), int(m.group(3)), m.group(1)


def _procs_with(arg: str) -> list[int]:
    pids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if arg.encode() in (d / "cmdline").read_bytes().split(b"\0"):
                    pids.append(int(d.name))
            except OSError:
                pass
    return pids


def test_serve_on_loopback_and_no_process_left(tmp_path):
    import socket
    import urllib.request

    web, grpc = free_port(), free_port()
    view = _viewer("--serve", "--web-port", str(web), "--grpc-port", str(grpc), "--no-data-warning", "1",
                   "--listen", f"tcp/127.0.0.1:{free_port()}")
    lines = _wait_line(view, "web viewer at", 60)
    web_port, grpc_port, url = _url_ports(lines)
    assert (web_port, grpc_port) == (web, grpc)
    page = urllib.request.urlopen(url, timeout=10)
    assert page.status == 200 and b"<html" in page.read().lower()
    with socket.create_connection(("127.0.0.1", grpc), timeout=5):
        pass
    assert _listening_addresses(web) == {"0100007F"} and _listening_addresses(grpc) == {"0100007F"}
    lines += _wait_line(view, "no data on", 30)  # nothing publishes: said, and it keeps waiting
    assert view.poll() is None
    server_pids = _procs_with(str(web))
    assert server_pids, "the rerun server runs as its own process"
    out, err = _stop(view)
    assert view.returncode == 0, err
    assert "Traceback" not in err
    deadline = time.monotonic() + 10
    while _procs_with(str(web)) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _procs_with(str(web)), "the rerun server outlived softtwin view"
    assert not _listening_addresses(web) and not _listening_addresses(grpc)


def _tiny_recording(path: Path, robot: str) -> Path:
    import numpy as np

    from softtwin import keys
    from softtwin.msgs import SchemaRegistry, header
    from softtwin.record.writer import Received, SessionWriter, WriterConfig

    reg = SchemaRegistry.default()
    t = "softtwin_msgs/msg/SensorFrame"
    w = SessionWriter(WriterConfig(output=path, fsync=False), reg, "tiny", {})
    for i in range(5):
        stamp = 1_800_000_000_000_000_000 + i * 10_000_000
        msg = dict(reg.defaults(t), header=header(stamp, "base"), channel_names=["a", "b"], values=np.arange(2.0) + i)
        w.write(Received(stamp, keys.data_key(robot, "sensors/raw"), reg.encode(t, msg), reg.zenoh_encoding(t),
                         None, stamp))
    return w.finish({})[0]


def test_serve_a_recording(tmp_path):
    rec = _tiny_recording(tmp_path / "tiny.mcap", "tiny")
    view = subprocess.Popen(softtwin_cmd("view", str(rec), "--serve", "--web-port", "0", "--grpc-port", "0",
                                         "--no-progress"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines = _wait_line(view, "web viewer at", 60)
    web, grpc, url = _url_ports(lines)
    _wait_line(view, "serving the recording", 60)
    import urllib.request

    assert urllib.request.urlopen(url, timeout=10).status == 200
    out, err = _stop(view)
    assert view.returncode == 0, err
    assert "view: 5 messages" in out
    assert not _listening_addresses(web) and not _procs_with(str(web))


def test_garbage_on_a_softtwin_key_is_counted_not_fatal(tmp_path):
    import numpy as np

    from softtwin import keys
    from softtwin.bus.session import BusConfig, open_session
    from softtwin.msgs import SchemaRegistry, header

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    view = _viewer("--robot", "garbage", "--save", str(tmp_path / "g.rrd"), "--listen", endpoint,
                   "--no-data-warning", "1")
    _wait_line(view, "Ctrl-C to stop", 60)
    reg = SchemaRegistry.default()
    t = "softtwin_msgs/msg/SensorFrame"
    session = open_session(BusConfig(connect=(endpoint,), listen=(), multicast=False))
    try:
        pub = session.declare_publisher(keys.data_key("garbage", "sensors/raw"), encoding=reg.zenoh_encoding(t))
        deadline = time.monotonic() + 10
        while not pub.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.05)
        good = dict(reg.defaults(t), header=header(time.time_ns(), "base"), channel_names=["a"], values=np.ones(1))
        pub.put(b"\x00\x01 this is not CDR")
        pub.put(reg.encode(t, good))
        pub.put(b"")
        time.sleep(1.0)
        pub.undeclare()
    finally:
        session.close()
    _wait_line(view, "did the publisher go away", 30)  # the peer went away: said, and it keeps waiting
    assert view.poll() is None
    out, err = _stop(view)
    assert view.returncode == 0, err
    assert "Traceback" not in err
    s = json.loads(out.strip().splitlines()[-1])
    assert s["received"] == 3 and s["undecodable"] == 2 and s["logged_messages"] == 1, s
    assert "2 undecodable" in err


@pytest.mark.parametrize("argv, message", [
    (["--live", "--robot", "Not A Robot!"], "invalid --robot"),
    (["--live", "some.mcap"], "not both"),
    ([], "or --live"),
    (["--live", "--max-mesh-hz", "0"], "--max-mesh-hz"),
    (["--live", "--save", "x.rrd", "--nice", "40"], "--nice"),
    (["--live", "--serve", "--web-port", "70000"], "--web-port"),
    (["--live"], "no display"),  # no --save/--serve and no display: the native viewer cannot be spawned
])
def test_bad_arguments_clear_message(argv, message):
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    p = subprocess.run(softtwin_cmd("view", *argv, "--no-multicast", "--listen", f"tcp/127.0.0.1:{free_port()}"),
                       capture_output=True, text=True, timeout=60, env=env)
    assert p.returncode == 2, (argv, p.stderr)
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("softtwin view: ") and message in lines[0], p.stderr


def test_serve_port_in_use_is_a_clear_error():
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen(1)
        port = busy.getsockname()[1]
        p = subprocess.run(softtwin_cmd("view", "--live", "--serve", "--web-port", str(port), "--grpc-port", "0",
                                        "--no-multicast", "--listen", f"tcp/127.0.0.1:{free_port()}"),
                           capture_output=True, text=True, timeout=60)
    assert p.returncode == 2, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and f"port {port}" in lines[0] and "--web-port" in lines[0], p.stderr
