"""flex-finger through the headset gateway: a real mosquitto, `softtwin stage arc` and
`softtwin gateway --profile flex-finger` as processes over real Zenoh; the retained rig names the
finger's bones and serves its glb, Curvature in -> armature poses out on MQTT with the arc's joint
angles (k times the bone spacing between consecutive segment bones)."""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from softtwin import keys, msgs
from softtwin.bus.ports import free_port
from softtwin.bus.publisher import StreamPublisher
from softtwin.bus.session import BusConfig, open_session
from softtwin.profiles import load_profile
from st_helpers import softtwin_cmd

pytestmark = [pytest.mark.e2e, pytest.mark.skipif(not (Path("/usr/sbin/mosquitto").exists()
                                                       and shutil.which("mosquitto_sub")),
                                                  reason="needs Debian's mosquitto and mosquitto-clients")]
PROFILE = load_profile("flex-finger")
K = 0.02


def wait_port(port: int, timeout_s: float = 10.0) -> bool:
    import socket

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return True
        time.sleep(0.05)
    return False


def test_gateway_serves_the_finger_rig_and_poses(tmp_path):
    port = free_port()
    conf = tmp_path / "mosquitto.conf"
    conf.write_text(f"user root\npersistence false\nallow_anonymous true\nlistener {port} 127.0.0.1\n")
    procs: list[subprocess.Popen] = []
    session = None
    try:
        procs.append(subprocess.Popen(["/usr/sbin/mosquitto", "-c", str(conf)], stdout=subprocess.DEVNULL,
                                      stderr=subprocess.DEVNULL))
        assert wait_port(port), "mosquitto did not listen"
        ep = f"tcp/127.0.0.1:{free_port()}"
        env = dict(os.environ)
        arc = subprocess.Popen(softtwin_cmd("stage", "arc", "--profile", "flex-finger", "--no-multicast",
                                            "--listen", ep), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True, env=env)
        gw = subprocess.Popen(softtwin_cmd("gateway", "--broker", f"mqtt://127.0.0.1:{port}", "--profile",
                                           "flex-finger", "--rig-vertices", "2000", "--max-rate", "0",
                                           "--no-multicast", "--listen", f"tcp/127.0.0.1:{free_port()}",
                                           "--connect", ep), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True, env=env)
        procs += [arc, gw]
        sub = subprocess.Popen(["mosquitto_sub", "-h", "127.0.0.1", "-p", str(port), "-t", "softtwin/flex1/#",
                                "-v", "-C", "4", "-W", "60"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True)
        procs.append(sub)
        session = open_session(BusConfig(connect=(ep,), listen=(), multicast=False))
        reg = msgs.SchemaRegistry.default()
        pub = StreamPublisher(session, keys.data_key("flex1", "camera/radius"), msgs.CURVATURE, reg)
        t_ns = 1_900_000_000_000_000_000
        while sub.poll() is None:
            pub.put({"header": msgs.header(t_ns, "camera"), "source": "camera", "status": 0,
                     "radius_mm": 1 / K, "curvature_per_mm": K, "residual_mm": 0.0, "point_count": 0,
                     "centre_px": np.zeros(0)})
            t_ns += 50_000_000
            time.sleep(0.1)
        out, err = sub.communicate(timeout=10)
        assert sub.returncode == 0, err
    finally:
        if session is not None:
            session.close()
        for p in reversed(procs):
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in procs:
            try:
                p.communicate(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.communicate()
    msgs_by_topic: dict[str, list[dict]] = {}
    for line in out.splitlines():
        topic_name, _, payload = line.partition(" ")
        msgs_by_topic.setdefault(topic_name, []).append(json.loads(payload))
    rig = msgs_by_topic["softtwin/flex1/rig"][0]
    assert rig["profile"] == "flex-finger" and rig["name"] == PROFILE.bone_names
    assert rig["parent"] == PROFILE.parent_indices and rig["mesh"]["path"] == "/rig/flex1.glb"
    poses = msgs_by_topic["softtwin/flex1/armature"]
    assert poses and all(p["name"] == PROFILE.bone_names for p in poses)
    # local rotations: none for the base and the first segment (the arc starts straight), then
    # k * 10 mm between consecutive segment heads, and k * 10 mm from seg_10 to the tip at the end
    q = np.array([[b["orientation"][c] for c in "xyzw"] for b in poses[-1]["poses"]], dtype=float)
    angles = 2 * np.arccos(np.clip(np.abs(q[:, 3]), 0, 1))
    assert angles[:2] == pytest.approx([0.0, 0.0], abs=1e-5)
    assert angles[2:] == pytest.approx([K * 10.0] * 10, abs=1e-5)
    assert math.isclose(sum(angles), K * PROFILE.actuator.chamber_length_mm, abs_tol=1e-4)
