"""Two processes cannot source one robot id: the second refuses to start and says who holds it.

Without the claim both would publish on `softtwin/<robot>/**` and every recorder on the bus would
interleave the two robots' streams (a calibration dataset whose labels come from another actuator).
"""

from __future__ import annotations

import subprocess
import time
import uuid

import pytest

from softtwin.bus.ports import free_port
from softtwin.bus.robot_claim import claim_holders
from softtwin.bus.session import BusConfig, open_session
from st_helpers import softtwin_cmd

pytestmark = pytest.mark.e2e


def test_a_second_source_under_a_live_robot_id_refuses_to_start():
    robot = "claim-" + uuid.uuid4().hex[:8]
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    first = subprocess.Popen(softtwin_cmd("stage", "source", "--robot", robot, "--duration", "30", "--rate", "50",
                                          "--no-multicast", "--listen", endpoint),
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    watcher = open_session(BusConfig(connect=(endpoint,), listen=(), multicast=False))
    try:
        deadline = time.monotonic() + 30
        while not claim_holders(watcher, robot) and time.monotonic() < deadline:
            assert first.poll() is None, first.communicate()[1]
            time.sleep(0.1)
        holders = claim_holders(watcher, robot)
        assert len(holders) == 1 and holders[0].startswith("run-")
        second = subprocess.run(softtwin_cmd("stage", "source", "--robot", robot, "--duration", "2", "--rate", "50",
                                             "--no-multicast", "--connect", endpoint, "--listen",
                                             f"tcp/127.0.0.1:{free_port()}"),
                                capture_output=True, text=True, timeout=60)
        assert second.returncode != 0
        assert f"robot id '{robot}' is already in use on this bus (by {holders[0]})" in second.stderr
        assert "Traceback" not in second.stderr
        assert first.poll() is None  # the first one runs on, untouched
    finally:
        watcher.close()
        first.terminate()
        first.communicate(timeout=30)
