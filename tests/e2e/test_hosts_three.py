"""The documented three-host layout on one machine, each host a network namespace.

storage (10.77.0.4): `softtwin router` and `softtwin record`; robot (10.77.0.2): the
virtual actuator (`stage source`) and the network (`stage ffnn`); compute (10.77.0.3):
`stage shape` and `stage skin`. Every process reaches the others only through the
router on the storage host (no multicast; the hosts' loopbacks are separate). The
recording must hold every stream at the source's rate with the armature of every
sensor frame, everything must stop cleanly and no namespace may be left.
"""

from __future__ import annotations

import signal
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from netns_hosts import HostNetwork, netns_unavailable, stray_namespaces

pytestmark = pytest.mark.e2e
ROBOT = "f1"
RATE_HZ = 20.0
RUN_S = 5.0
ROUTER_PORT = 7447  # each host has its own port space: no clash with anything on this machine

_REASON = netns_unavailable()
ROBOT_HOST_CONFIG = """{
  // robot host: peers that reach the others through the router on the storage host
  mode: "peer",
  listen: { endpoints: ["tcp/%(robot_ip)s:0"] },
  connect: { endpoints: ["%(router)s"] },
  scouting: { multicast: { enabled: false }, gossip: { enabled: true } },
}
"""


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    from softtwin.pipeline.model_setup import ensure_model
    from softtwin.profiles import load_profile

    path, _ = ensure_model(load_profile("bellows-finger"), tmp_path_factory.mktemp("hosts-model") / "m.onnx",
                           n=300, say=lambda m: None)
    return path


def _softtwin(*args: str) -> list[str]:
    return [sys.executable, "-m", "softtwin", *args]


def _read(path: Path) -> dict[str, list]:
    per_topic: dict[str, list] = defaultdict(list)
    with open(path, "rb") as f:
        for _, channel, _, decoded in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            per_topic[channel.topic].append(decoded)
    return per_topic


def _stamp_ns(decoded) -> int:
    return int(decoded.header.stamp.sec) * 1_000_000_000 + int(decoded.header.stamp.nanosec)


@pytest.mark.skipif(_REASON is not None, reason=f"no network namespaces: {_REASON}")
def test_pipeline_across_three_hosts_through_a_router(tmp_path, model):
    out = tmp_path / "three-hosts.mcap"
    with HostNetwork(("robot", "compute", "storage")) as net:
        run_id = net.run_id
        ips = {h: net.ip(h) for h in ("robot", "compute", "storage")}
        router_ep = f"tcp/{net.ip('storage')}:{ROUTER_PORT}"
        router = net.start("storage", _softtwin("router", "--listen", router_ep, "--no-multicast"), "router")
        assert router.wait_line("out", "listening on") == f"listening on {router_ep}"

        def client(*args: str) -> list[str]:
            return _softtwin(*args, "--mode", "client", "--connect", router_ep, "--no-multicast")

        # The robot host's processes are peers from a config file: gossip on (peers that meet only through a
        # router need it to find each other), multicast off, listening on the robot's own address.
        robot_conf = tmp_path / "robot-host.json5"
        robot_conf.write_text(ROBOT_HOST_CONFIG % {"robot_ip": ips["robot"], "router": router_ep})

        def peer(*args: str) -> list[str]:
            return _softtwin(*args, "--zenoh-config", str(robot_conf))

        rec = net.start("storage", client("record", f"softtwin/{ROBOT}/**", "-o", str(out)), "record")
        rec.wait_line("err", "Ctrl-C to stop")
        stages = {
            "skin": net.start("compute", client("stage", "skin", "--mesh-vertices", "2000"), "skin"),
            "shape": net.start("compute", client("stage", "shape"), "shape"),
            "ffnn": net.start("robot", peer("stage", "ffnn", "--model", str(model)), "ffnn"),
        }
        for proc in stages.values():
            proc.wait_line("err", "Ctrl-C to stop")
        time.sleep(1.0)  # the last declarations reach the router before the first frame
        src = net.start("robot", peer("stage", "source", "--rate", str(RATE_HZ), "--duration", str(RUN_S)),
                        "source")
        src.p.wait(timeout=RUN_S + 60)
        source = src.stop()["source"]
        time.sleep(1.0)  # the last frames through the stages
        summaries = {name: stages[name].stop()[name] for name in ("ffnn", "shape", "skin")}
        rec_summary = rec.stop()
        router.stop(signal.SIGTERM)
        joined = [ln for ln in router.out if ln.startswith("joined ")]
    assert stray_namespaces(run_id) == []

    # the router saw every process: 3 clients (record, shape, skin) and 2 peers (ffnn, source)
    assert sum(ln.startswith("joined client ") for ln in joined) == 3, joined
    assert sum(ln.startswith("joined peer ") for ln in joined) == 2, joined
    # ... each from its own host's address
    for host, count in (("robot", 2), ("compute", 2), ("storage", 1)):
        assert sum(f"via tcp/{ips[host]}:" in ln for ln in joined) == count, (host, joined)
    # every frame went through every stage, across the hosts
    # (the source's own summary can miss its last frame: it is read before its thread ends; count the recording)
    per_topic = _read(out)
    key = f"softtwin/{ROBOT}/"
    sensors = [_stamp_ns(d) for d in per_topic[key + "sensors/raw"]]
    n = len(sensors)
    assert n >= 0.5 * RATE_HZ * RUN_S and source["dropped"] == 0, (n, source)
    for name in ("ffnn", "shape", "skin"):
        out_n = summaries[name]["out"]
        assert summaries[name]["in"] == n and (out_n == n or name == "skin"), (name, summaries[name], n)
        assert summaries[name]["decode_errors"] == summaries[name]["step_errors"] == 0, summaries[name]
    assert rec_summary["dropped"] == 0 and rec_summary["error"] is None, rec_summary
    for stream in ("markers", "spline", "armature"):
        stamps = [_stamp_ns(d) for d in per_topic[key + stream]]
        # each stream at the source's rate: one sample per sensor frame, same stamps
        assert sorted(stamps) == sorted(sensors), f"{stream}: {len(stamps)} samples for {n} frames"
    # the mesh at most at its rate limit (30 Hz in sensor time): frames the source stamped closer are skipped
    mesh = sorted(_stamp_ns(d) for d in per_topic[key + "mesh"])
    assert len(mesh) == summaries["skin"]["out"] >= 0.5 * n and set(mesh) <= set(sensors), (len(mesh), n)
    assert min(np.diff(mesh)) >= 1e9 / 30.0 - 1, "the mesh rate limit did not hold"
    period_ns = float(np.median(np.diff(sorted(sensors))))
    assert period_ns == pytest.approx(1e9 / RATE_HZ, rel=0.2), period_ns
    # the armature arrives end to end: the profile's bones with finite positions
    from softtwin.profiles import load_profile

    bone_names = list(load_profile("bellows-finger").bone_names)
    for pose in per_topic[key + "armature"]:
        assert list(pose.bone_names) == bone_names
        assert len(pose.positions_mm) == 3 * len(bone_names) and np.all(np.isfinite(pose.positions_mm))
    for stage in ("ffnn", "shape", "skin"):
        assert per_topic.get(key + f"diag/{stage}"), f"no diagnostics of {stage} from across the hosts"
