"""flex-finger live, recorded and viewed: `softtwin run --profile flex-finger` (the emulated
pressure station as the source, the camera's radius, the constant-curvature armature, the mesh)
beside `softtwin record` over real Zenoh (multicast off, free ports). The finalized MCAP holds every
stream of the chain: each armature has the stamp of a station sample and the curvature the camera
measured for it, which follows the emulated finger's true curvature; `softtwin view --save` draws
the finger's mesh and armature from the file."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from collections import defaultdict

import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from softtwin.bus.ports import free_port
from softtwin.profiles import load_profile
from softtwin.shape.constant_curvature import CURVATURE_PARAMETER
from softtwin.view.convert import ConvertConfig
from st_helpers import RERUN, rrd_rows, run_softtwin, shown_mesh_frames, softtwin_cmd

pytestmark = pytest.mark.e2e
ROBOT = "flexrec"


def stamp(d) -> tuple[int, int]:
    return d.header.stamp.sec, d.header.stamp.nanosec


def test_run_record_view(tmp_path):
    ep = f"tcp/127.0.0.1:{free_port()}"
    out = tmp_path / "flex.mcap"
    env = dict(os.environ)
    rec = subprocess.Popen(softtwin_cmd("record", f"softtwin/{ROBOT}/**", "-o", str(out), "--no-multicast",
                                        "--listen", ep), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           text=True, env=env)
    try:
        time.sleep(1.0)   # the recorder's session up before the run connects (it also catches up on latched topics)
        run = run_softtwin("run", "--profile", "flex-finger", "--robot", ROBOT, "--duration", "8",
                           "--mesh-vertices", "2000", "--no-multicast", "--listen", f"tcp/127.0.0.1:{free_port()}",
                           "--connect", ep, timeout=120)
        assert run.returncode == 0 and "Traceback" not in run.stderr, run.stderr
    finally:
        if rec.poll() is None:
            rec.send_signal(signal.SIGINT)
        _, rec_err = rec.communicate(timeout=60)
    assert rec.returncode == 0 and "Traceback" not in rec_err, rec_err
    per_topic: dict[str, list] = defaultdict(list)
    with open(out, "rb") as f:
        for schema, channel, _message, decoded in make_reader(f, decoder_factories=[DecoderFactory()]) \
                .iter_decoded_messages():
            per_topic[channel.topic[len(f"softtwin/{ROBOT}/"):]].append((schema.name, decoded))
    for stream in ("sensors/raw", "truth/radius", "camera/image", "camera/radius", "armature", "mesh"):
        assert len(per_topic[stream]) >= 5, (stream, {k: len(v) for k, v in per_topic.items()})
    assert len(per_topic["mesh/topology"]) == 1
    profile = load_profile("flex-finger")
    raw = [d for _, d in per_topic["sensors/raw"]]
    assert list(raw[0].channel_names) == profile.sensors.channel_names and raw[0].source == "station:emulated"
    assert list(raw[0].units) == list(profile.sensors.units)
    stamps = [stamp(d) for d in raw]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
    assert [d.sample_index for d in raw] == sorted(d.sample_index for d in raw)
    truth = {stamp(d): d for _, d in per_topic["truth/radius"]}
    camera = {stamp(d): d for _, d in per_topic["camera/radius"]}
    assert set(camera) <= set(stamps) and set(truth) <= set(stamps)
    assert {s for s, _ in per_topic["armature"]} == {"softtwin_msgs/msg/ArmaturePose"}
    for _, arm in per_topic["armature"]:
        cam = camera[stamp(arm)]                    # the radius this armature was made from
        k = arm.parameters[list(arm.parameter_names).index(CURVATURE_PARAMETER)]
        assert cam.status in (0, 2) and k == (cam.curvature_per_mm if cam.status == 0 else 0.0)
        # the camera sees the true arc (a frame is only rendered from a known truth, so there is one):
        # within 5 % (or 0.5e-3 /mm, a radius of 2 m, near straight)
        k_true = truth[stamp(arm)].curvature_per_mm
        assert abs(k - k_true) <= 0.05 * abs(k_true) + 5e-4, (k, k_true)
    assert {stamp(d) for _, d in per_topic["mesh"]} <= {stamp(d) for _, d in per_topic["armature"]}

    if RERUN is None:
        pytest.skip("the rerun CLI is not installed: the .rrd is not checked")
    rrd = tmp_path / "flex.rrd"
    view = run_softtwin("view", str(out), "--save", str(rrd), "--robot", ROBOT, timeout=120)
    assert view.returncode == 0 and "Traceback" not in view.stderr, view.stderr
    temporal, static, columns = rrd_rows(rrd)
    cfg = ConvertConfig()
    mesh_shown = shown_mesh_frames(out, cfg.mesh_hz, cfg.mesh_tolerance_mm, ROBOT)
    assert 0 < mesh_shown <= len(per_topic["mesh"])
    assert temporal[f"/world/{ROBOT}/mesh"] == mesh_shown
    assert temporal[f"/world/{ROBOT}/armature/joints"] == len(per_topic["armature"])
    assert static[f"/world/{ROBOT}/mesh"] == 1 and "Mesh3D:triangle_indices" in columns[f"/world/{ROBOT}/mesh"]
    assert temporal[f"/camera/{ROBOT}/image"] == len(per_topic["camera/image"])


def test_session_recording_replayed_through_the_pipeline(tmp_path):
    """A `softtwin session` recording (F1's station session) replayed by `softtwin run --source
    replay:`: its camera frames go through the curvature, arc and skin stages again."""
    rec = tmp_path / "session.mcap"
    bus = ["--no-multicast", "--listen", f"tcp/127.0.0.1:{free_port()}"]
    s = run_softtwin("session", "--profile", "flex-finger", "--robot", ROBOT, "--duration", "3", "-o", str(rec),
                     "--json", *bus, timeout=120)
    assert s.returncode == 0 and rec.exists(), s.stderr
    with open(rec, "rb") as f:
        frames = sum(1 for _s, ch, _m in make_reader(f).iter_messages() if ch.topic.endswith("/camera/image"))
    assert frames >= 5
    r = run_softtwin("run", "--profile", "flex-finger", "--robot", ROBOT, "--source", f"replay:{rec}",
                     "--duration", "60", "--mesh-vertices", "1000", "--no-multicast", "--listen",
                     f"tcp/127.0.0.1:{free_port()}", timeout=120)
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    # the last frame may still be in the curvature stage when the replay ends and the run stops
    assert frames - 1 <= summary["curvature"]["in"] <= frames
    arc = summary["arc"]
    assert arc["in"] == summary["curvature"]["out"] and arc["rejected"] == 0
    assert arc["out"] == arc["ok"] + arc["straight"] == arc["in"] - arc["no_fit"] - arc["degenerate"]
    assert summary["skin"]["out"] >= arc["out"] - 1 and "source" not in summary
