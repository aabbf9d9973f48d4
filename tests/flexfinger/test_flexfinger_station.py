"""`softtwin run --profile flex-finger`: the emulated pressure station as the live source, the
camera's radius, the constant-curvature armature and the mesh, over real Zenoh (multicast off,
free ports). Every armature has the stamp of a station sample and the curvature the camera
measured for it, which follows the emulated finger's true curvature."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import threading
import time

import numpy as np
import pytest

from softtwin import keys, msgs
from softtwin.bench.ports import free_port
from softtwin.bus.session import BusConfig, open_session
from softtwin.profiles import load_profile
from softtwin.shape.constant_curvature import CURVATURE_PARAMETER
from st_helpers import softtwin_cmd

pytestmark = pytest.mark.e2e
PROFILE = load_profile("flex-finger")
STREAMS = ("sensors/raw", "truth/radius", "camera/image", "camera/radius", "armature", "mesh")


def test_run_with_the_emulated_station():
    ep = f"tcp/127.0.0.1:{free_port()}"
    reg = msgs.SchemaRegistry.default()
    got: dict[str, list[dict]] = {s: [] for s in STREAMS}
    lock = threading.Lock()
    session = open_session(BusConfig(listen=(ep,), multicast=False))

    def collector(stream):
        type_name = keys.stream(stream).type_name

        def on_sample(sample):
            msg = reg.decode(type_name, sample.payload.to_bytes())
            with lock:
                got[stream].append(msg)
        return on_sample

    subs = [session.declare_subscriber(keys.data_key("flex1", s), collector(s)) for s in STREAMS]
    run = subprocess.Popen(softtwin_cmd("run", "--profile", "flex-finger", "--duration", "60", "--mesh-vertices",
                                        "2000", "--no-multicast", "--listen", f"tcp/127.0.0.1:{free_port()}",
                                        "--connect", ep), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           env=dict(os.environ))
    try:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and run.poll() is None:
            with lock:
                if len(got["armature"]) >= 25 and len(got["mesh"]) >= 5:
                    break
            time.sleep(0.1)
    finally:
        if run.poll() is None:
            run.send_signal(signal.SIGINT)
        out, err = run.communicate(timeout=60)
        for s in subs:
            s.undeclare()
        session.close()
    assert run.returncode == 0 and "Traceback" not in err, err
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["source"]["out"] >= 25 and summary["arc"]["rejected"] == 0

    raw = got["sensors/raw"]
    assert len(raw) >= 25, err
    assert list(raw[0]["channel_names"]) == PROFILE.sensors.channel_names
    assert list(raw[0]["units"]) == list(PROFILE.sensors.units) and raw[0]["source"] == "station:emulated"
    stamps = [msgs.stamp_to_ns(m["header"]["stamp"]) for m in raw]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
    index = [int(m["sample_index"]) for m in raw]
    assert index == sorted(index)
    truth = {msgs.stamp_to_ns(m["header"]["stamp"]): m for m in got["truth/radius"]}
    camera = {msgs.stamp_to_ns(m["header"]["stamp"]): m for m in got["camera/radius"]}
    assert set(camera) <= set(stamps) and set(truth) <= set(stamps)
    for arm in got["armature"]:
        t = msgs.stamp_to_ns(arm["header"]["stamp"])
        cam = camera[t]                                       # the radius the armature was made from
        k = float(np.asarray(arm["parameters"])[list(arm["parameter_names"]).index(CURVATURE_PARAMETER)])
        assert cam["status"] in (0, 2)
        assert k == (float(cam["curvature_per_mm"]) if cam["status"] == 0 else 0.0)
        # the camera sees the true arc: within 5 % (or 0.5e-3 /mm, a radius of 2 m, near straight)
        k_true = float(truth[t]["curvature_per_mm"])
        assert abs(k - k_true) <= 0.05 * abs(k_true) + 5e-4, (k, k_true)
    mesh_stamps = {msgs.stamp_to_ns(m["header"]["stamp"]) for m in got["mesh"]}
    assert mesh_stamps <= {msgs.stamp_to_ns(a["header"]["stamp"]) for a in got["armature"]}
