"""Two processes cannot source one robot id (a live source, a replay): the second refuses and says who holds it.

Without the claim both would publish on `softtwin/<robot>/**` and every recorder on the bus would
interleave the two robots' streams (a calibration dataset whose labels come from another actuator).
"""

from __future__ import annotations

import subprocess
import time
import uuid

import pytest
from mcap.writer import Writer

from softtwin.bus.ports import free_port
from softtwin.bus.robot_claim import RobotClaim, claim_holders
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


def _recording_of(path, robot: str) -> None:
    """A small recording of `robot`'s sensors/raw (payloads are replayed as bytes, never decoded)."""
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="softtwin-test")
        schema = w.register_schema("softtwin_msgs/msg/SensorFrame", "ros2msg", b"float64 x\n")
        ch = w.register_channel(f"softtwin/{robot}/sensors/raw", "cdr", schema)
        for i in range(20):
            t = 1_700_000_000_000_000_000 + i * 10_000_000
            w.add_message(ch, log_time=t, publish_time=t, data=b"\0\1\0\0" + bytes(8), sequence=i)
        w.finish()


def test_a_replay_claims_the_robots_it_puts_back_on_the_bus(tmp_path):
    robot = "claim-" + uuid.uuid4().hex[:8]
    rec = tmp_path / "rec.mcap"
    _recording_of(rec, robot)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    live = open_session(BusConfig(listen=(endpoint,), multicast=False))
    claim = RobotClaim(live, robot, "run")
    try:
        flags = ("--no-multicast", "--connect", endpoint, "--listen", f"tcp/127.0.0.1:{free_port()}",
                 "--wait-subscribers", "0")
        refused = subprocess.run(softtwin_cmd("replay", str(rec), *flags), capture_output=True, text=True, timeout=60)
        assert refused.returncode != 0
        assert f"cannot replay: robot id '{robot}' is already in use on this bus (by {claim.holder})" in refused.stderr
        assert "Traceback" not in refused.stderr
        claim.close()
        played = subprocess.run(softtwin_cmd("replay", str(rec), *flags), capture_output=True, text=True, timeout=60)
        assert played.returncode == 0, played.stderr
        assert '"published": 20' in played.stdout
        prefixed = subprocess.run(softtwin_cmd("replay", str(rec), "--prefix", "again", *flags), capture_output=True,
                                  text=True, timeout=60)
        assert prefixed.returncode == 0, prefixed.stderr   # other keys: no claim needed
    finally:
        claim.close()
        live.close()
