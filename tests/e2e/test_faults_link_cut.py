"""Fault: the robot host's link cut for 5 s, then restored (three test hosts in network namespaces).

Layout as in test_hosts_three: storage (router, recorder), robot (source, ffnn: peers through
the router), compute (shape, skin: clients). The robot's switch port goes down for 5 s (packets
vanish, no reset: a pulled cable) while the source keeps sampling at 50 Hz, once with Zenoh's
default lease (the cut is bridged: nothing lost) and once with a 2 s lease (the transports
close: frames lost, counted, everyone reconnects by themselves). Checked:
- nobody is restarted: the stages and the recorder go on by themselves after the restore, and
  sensor frames are recorded again after it (how soon is measured, see docs/benchmarks.md, "faults");
- the recording shows the cut: a hole of about the cut's length in the sensor frames' log times;
- the loss is accounted for: the recorder's sequence-gap counter equals the sequence numbers
  missing from the file, and recorded frames plus counted gaps are every frame the source sent;
- nothing else is lost: every marker that reached the compute host became a spline and an
  armature (same stamps), and no stage dropped or failed to decode anything.
"""

from __future__ import annotations

import json
import signal
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from netns_hosts import HostNetwork, netns_unavailable, stray_namespaces

pytestmark = pytest.mark.e2e
ROBOT = "f1"
RATE_HZ = 50.0
CUT_S = 5.0
ROUTER_PORT = 7447
_REASON = netns_unavailable()
PEER_CONFIG = """{
  mode: "peer",
  listen: { endpoints: ["tcp/%(ip)s:0"] },
  connect: { endpoints: ["%(router)s"] },
  scouting: { multicast: { enabled: false }, gossip: { enabled: true } },
  %(transport)s
}
"""
CLIENT_CONFIG = """{
  mode: "client",
  connect: { endpoints: ["%(router)s"] },
  scouting: { multicast: { enabled: false } },
  %(transport)s
}
"""
# Zenoh's default lease (10 s) outlasts the 5 s cut: frames wait in the send queues, nothing is lost.
# A 2 s lease makes the same cut close the transports: frames are lost, counted, and everyone reconnects.
LEASES_MS = (None, 2000)
KEY = f"softtwin/{ROBOT}/"


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    from softtwin.pipeline.model_setup import ensure_model
    from softtwin.profiles import load_profile

    path, _ = ensure_model(load_profile("bellows-finger"), tmp_path_factory.mktemp("cut-model") / "m.onnx",
                           n=300, say=lambda m: None)
    return path


def _softtwin(*args: str) -> list[str]:
    return [sys.executable, "-m", "softtwin", *args]


def _read(path: Path) -> tuple[dict[str, list[tuple[int, int, int]]], dict[str, str]]:
    """Per topic (log_time, sequence, header stamp) sorted by sequence; and the last stats record."""
    from mcap_ros2.decoder import DecoderFactory

    per: dict[str, list] = defaultdict(list)
    stats: dict[str, str] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        topics = [KEY + s for s in ("sensors/raw", "markers", "spline", "armature")]
        for _, channel, message, decoded in reader.iter_decoded_messages(topics=topics):
            stamp = int(decoded.header.stamp.sec) * 1_000_000_000 + int(decoded.header.stamp.nanosec)
            per[channel.topic].append((message.log_time, message.sequence, stamp))
        for md in reader.iter_metadata():
            if md.name == "softtwin.stats":
                stats = dict(md.metadata)
    return {k: sorted(v, key=lambda r: r[1]) for k, v in per.items()}, stats


@pytest.mark.skipif(_REASON is not None, reason=f"no network namespaces: {_REASON}")
@pytest.mark.parametrize("lease_ms", LEASES_MS, ids=["default-lease", "lease-2s"])
def test_link_cut_for_5_s_then_restored_resumes_and_accounts_for_every_sample(tmp_path, model, lease_ms):
    out = tmp_path / "cut.mcap"
    with HostNetwork(("robot", "compute", "storage")) as net:
        run_id = net.run_id
        router_ep = f"tcp/{net.ip('storage')}:{ROUTER_PORT}"
        router = net.start("storage", _softtwin("router", "--listen", router_ep, "--no-multicast"), "router")
        router.wait_line("out", "listening on", timeout=120)
        transport = "" if lease_ms is None else "transport: { link: { tx: { lease: %d } } }," % lease_ms
        conf = tmp_path / "robot.json5"
        conf.write_text(PEER_CONFIG % {"ip": net.ip("robot"), "router": router_ep, "transport": transport})
        client_conf = tmp_path / "client.json5"
        client_conf.write_text(CLIENT_CONFIG % {"router": router_ep, "transport": transport})

        def client(*args: str) -> list[str]:
            return _softtwin(*args, "--zenoh-config", str(client_conf))

        rec = net.start("storage", client("record", f"softtwin/{ROBOT}/**", "-o", str(out)), "record")
        stages = {"skin": net.start("compute", client("stage", "skin", "--mesh-vertices", "2000"), "skin"),
                  "shape": net.start("compute", client("stage", "shape"), "shape"),
                  "ffnn": net.start("robot", _softtwin("stage", "ffnn", "--model", str(model),
                                                       "--zenoh-config", str(conf)), "ffnn")}
        for proc in (rec, *stages.values()):
            proc.wait_line("err", "Ctrl-C to stop", timeout=120)
        time.sleep(1.0)
        src = net.start("robot", _softtwin("stage", "source", "--rate", str(RATE_HZ), "--duration", "16",
                                           "--zenoh-config", str(conf)), "source")
        src.wait_line("err", "Ctrl-C to stop", timeout=120)
        time.sleep(3.0)
        cut_ns = time.time_ns()
        net.cut("robot")
        time.sleep(CUT_S)
        net.restore("robot")
        restored_ns = time.time_ns()
        src.p.wait(timeout=180)
        source = src.stop()["source"]
        time.sleep(2.0)  # the last frames through the stages
        summaries = {name: stages[name].stop()[name] for name in ("ffnn", "shape", "skin")}
        rec_summary = rec.stop()
        router.stop(signal.SIGTERM)
    assert stray_namespaces(run_id) == []
    assert rec_summary["error"] is None and rec_summary["dropped"] == 0, rec_summary

    per, stats = _read(out)
    sensors = per[KEY + "sensors/raw"]
    log_ns = np.array(sorted(r[0] for r in sensors))
    seqs = [r[1] for r in sensors]
    # the stages reconnected by themselves: frames recorded after the restore, the source's last ones too
    after = log_ns[log_ns > restored_ns]
    assert len(after) > RATE_HZ, "nothing (or almost nothing) recorded after the link came back"
    resume_s = (after[0] - restored_ns) / 1e9
    # the recording shows the cut: a hole in the log times of about its length, where the cut was
    holes = np.diff(log_ns)
    widest = int(np.argmax(holes))
    assert holes[widest] / 1e9 > 0.8 * CUT_S, f"no hole of the cut's length (widest {holes[widest] / 1e9:.2f} s)"
    assert log_ns[widest] <= cut_ns + 1e9 and log_ns[widest + 1] >= restored_ns - 1e9
    # the loss is accounted for: counted gaps = missing sequence numbers; recorded + gaps = everything sent
    missing = sum(b - a - 1 for a, b in zip(seqs, seqs[1:]))
    assert int(stats.get(f"sequence_gap.{KEY}sensors/raw", "0")) == missing, stats
    assert seqs[0] == 0 and len(seqs) + missing == seqs[-1] + 1
    assert seqs[-1] + 1 >= source["out"] - 1, (seqs[-1], source)  # its summary can miss its very last frame
    # nothing else is lost: every marker that reached the compute host became a spline and an armature
    markers = {r[2] for r in per[KEY + "markers"]}
    spline, armature = [r[2] for r in per[KEY + "spline"]], [r[2] for r in per[KEY + "armature"]]
    assert sorted(spline) == sorted(armature) and set(spline) <= markers
    assert summaries["shape"]["out"] == summaries["shape"]["in"] == len(spline)
    assert summaries["ffnn"]["in"] >= len(sensors)  # ffnn is on the robot host: the cut is not between them
    for name, s in summaries.items():
        assert s["dropped"] == s["decode_errors"] == s["step_errors"] == 0, (name, s)
    if lease_ms is not None:
        assert missing > 0, "a cut longer than the lease lost nothing? the transport should have closed"
    print(json.dumps({"lease_ms": lease_ms, "resume_after_restore_s": round(resume_s, 3),
                      "hole_s": round(holes[widest] / 1e9, 3),
                      "sensor_frames_sent": seqs[-1] + 1, "recorded": len(seqs), "lost_counted": missing,
                      "ffnn_in": summaries["ffnn"]["in"], "shape_in": summaries["shape"]["in"]}))
