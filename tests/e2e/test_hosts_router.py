"""`softtwin router` alone on loopback: two client processes that can only meet through it
talk, it reports them joining and leaving, SIGTERM ends it cleanly; bad configs are refused
with one line."""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import time

import pytest
from mcap.reader import make_reader

from softtwin.bus.ports import free_port
from softtwin.cli.main import main
from st_helpers import softtwin_cmd

pytestmark = pytest.mark.e2e
ROBOT = "rt1"


def _start_router(*flags: str) -> tuple[subprocess.Popen, str]:
    router = subprocess.Popen(softtwin_cmd("router", *flags), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True, env=dict(os.environ))
    first = router.stdout.readline()
    assert first.startswith("router "), (first, router.stderr.read() if router.poll() is not None else "")
    listening = router.stdout.readline().strip()
    assert listening.startswith("listening on tcp/127.0.0.1:"), listening
    return router, listening.removeprefix("listening on ")


def test_two_clients_talk_through_the_router_and_sigterm_ends_it(tmp_path):
    router, endpoint = _start_router("--listen", f"tcp/127.0.0.1:{free_port()}", "--no-multicast")
    client = ("--mode", "client", "--connect", endpoint, "--no-multicast")
    out = tmp_path / "via-router.mcap"
    try:
        rec = subprocess.Popen(softtwin_cmd("record", f"softtwin/{ROBOT}/**", "-o", str(out), *client),
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        ready = rec.stderr.readline()
        assert ready.startswith("recording"), ready
        src = subprocess.run(softtwin_cmd("stage", "source", "--robot", ROBOT, "--rate", "50", "--duration", "2",
                                          *client), capture_output=True, text=True, timeout=60)
        assert src.returncode == 0, src.stderr
        rec.send_signal(signal.SIGINT)
        rec_out, rec_err = rec.communicate(timeout=30)
        assert rec.returncode == 0, rec_err
        summary = json.loads(rec_out.strip().splitlines()[-1])
        assert summary["written"] >= 50 and summary["dropped"] == 0, summary
        with open(out, "rb") as f:
            topics = {c.topic for _, c, _ in make_reader(f).iter_messages()}
        assert f"softtwin/{ROBOT}/sensors/raw" in topics
    finally:
        time.sleep(1.0)  # the router learns of the recorder's close asynchronously
        router.send_signal(signal.SIGTERM)
        r_out, r_err = router.communicate(timeout=30)
    assert router.returncode == 0, r_err
    lines = r_out.strip().splitlines()
    assert sum(ln.startswith("joined client ") for ln in lines) == 2, lines
    left = sum(ln.startswith("left client ") for ln in lines)
    # the source's leave is always seen (it ended 2 s before); the recorder's may race the SIGTERM
    assert 1 <= left <= 2 and json.loads(lines[-1])["left"] == left, lines
    assert any("via tcp/127.0.0.1:" in ln for ln in lines if ln.startswith("joined")), lines
    assert json.loads(lines[-1])["joined"] == 2
    assert "Traceback" not in r_err


def test_router_takes_its_endpoints_from_a_config_file(tmp_path):
    port = free_port()
    conf = tmp_path / "router.json5"
    conf.write_text('// storage host\n{\n  listen: { endpoints: ["tcp/127.0.0.1:%d"] },\n'
                    '  scouting: { multicast: { enabled: false } },\n}\n' % port)
    router, endpoint = _start_router("--zenoh-config", str(conf))
    router.send_signal(signal.SIGINT)
    out, err = router.communicate(timeout=30)
    assert endpoint == f"tcp/127.0.0.1:{port}"
    assert router.returncode == 0, err


def _config(tmp_path, name: str, text: str | bytes):
    path = tmp_path / name
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    return path


@pytest.mark.parametrize(("name", "text", "expected"), [
    (None, None, "no such file"),
    ("broken.json5", '{\n  mode: "router"\n  listen: }\n', r"broken\.json5:\d+:\d+: not valid JSON5 \(expected"),
    ("types.json5", '{ listen: { endpoints: "tcp/127.0.0.1:7447" } }', "wrong type: string"),
    ("flag.json5", '{ scouting: { multicast: { enabled: "yes" } } }', "expected a boolean"),
    ("noproto.json5", '{ listen: { endpoints: ["127.0.0.1:7447"] } }', r"endpoint '127\.0\.0\.1:7447' is not"),
    ("unknown.json5", '{ lisen: { endpoints: [] } }', "unknown key `lisen`"),
    ("empty.json5", "  \n", "is empty"),
    ("binary.json5", b"\x89PNG\r\n\x1a\n\x00", "not UTF-8"),
    ("list.json5", "[1, 2]", "top level must be an object"),
    ("router.txt", "{}", r"must end in \.json5"),
])
def test_bad_config_files_are_refused_in_one_line(tmp_path, capsys, name, text, expected):
    path = tmp_path / "missing.json5" if name is None else _config(tmp_path, name, text)
    assert main(["router", "--zenoh-config", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("softtwin: error: cannot load Zenoh config"), err
    assert re.search(expected, err) and err.count("\n") == 1 and ".rs:" not in err, err


def test_bad_flags_are_refused_in_one_line(capsys):
    assert main(["router", "--listen", "127.0.0.1:7447"]) == 2
    err = capsys.readouterr().err
    assert "has no protocol" in err and err.count("\n") == 1, err
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert main(["router", "--listen", f"tcp/127.0.0.1:{port}", "--no-multicast"]) == 2
        err = capsys.readouterr().err
        assert "cannot start the router" in err and "Address already in use" in err, err
        assert err.count("\n") == 1 and ".rs:" not in err, err
    # The same validation serves every command's --zenoh-config.
    assert main(["stage", "source", "--zenoh-config", "/nonexistent/z.json5", "--duration", "1"]) == 2
    assert "no such file" in capsys.readouterr().err
