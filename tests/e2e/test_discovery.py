"""Two softtwin commands started with no bus flags find each other (multicast scouting on loopback).

This is the one test that uses the default bus configuration on purpose; a
unique robot id keeps it apart from anything else on this machine.
"""

from __future__ import annotations

import json
import signal
import subprocess
import time
import uuid

import pytest
from mcap.reader import make_reader

from st_helpers import softtwin_cmd

pytestmark = pytest.mark.e2e


def test_default_flags_find_each_other(tmp_path):
    robot = "disc-" + uuid.uuid4().hex[:8]
    out = tmp_path / "disc.mcap"
    rec = subprocess.Popen(softtwin_cmd("record", f"softtwin/{robot}/**", "-o", str(out), "--quiet"),
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(1.0)
    src = subprocess.run(softtwin_cmd("stage", "source", "--robot", robot, "--duration", "3", "--rate", "50"),
                         capture_output=True, text=True, timeout=60)
    assert src.returncode == 0, src.stderr
    time.sleep(0.5)
    rec.send_signal(signal.SIGINT)
    stdout, stderr = rec.communicate(timeout=30)
    assert rec.returncode == 0, stderr
    summary = json.loads(stdout.strip().splitlines()[-1])
    assert summary["written"] > 50, summary
    with open(out, "rb") as f:
        topics = {c.topic for _, c, _ in make_reader(f).iter_messages()}
    assert f"softtwin/{robot}/sensors/raw" in topics
