"""flex-finger over real Zenoh (multicast off, free ports): the arc and skin stages as two
`softtwin stage` processes; Curvature messages published on camera/radius -> armature and mesh
come out with the input's stamps, failed fits are counted and give nothing. CLI garbage refused
with a clear message (in this process: no interpreter start per case)."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import threading
import time

import numpy as np
import pytest
import zenoh

from softtwin import keys, msgs
from softtwin.bus.ports import free_port
from softtwin.bus.publisher import StreamPublisher
from softtwin.bus.session import BusConfig, open_session
from softtwin.cli.main import main
from softtwin.profiles import load_profile
from softtwin.shape.constant_curvature import STATUS_DEGENERATE, STATUS_NO_FIT, STATUS_OK, STATUS_STRAIGHT
from st_helpers import softtwin_cmd

pytestmark = pytest.mark.e2e
ROBOT = "flex1"
PROFILE = load_profile("flex-finger")
T0 = 1_800_000_000_000_000_000


def curvature(t_ns: int, status: int, k: float = 0.0) -> dict:
    return {"header": msgs.header(t_ns, "camera"), "source": "camera", "status": status,
            "radius_mm": 1.0 / k if status == STATUS_OK else 0.0, "curvature_per_mm": k,
            "residual_mm": 0.0, "point_count": 0, "centre_px": np.zeros(0)}


class Collect:
    def __init__(self, session, stream: str, reg) -> None:
        self.items: list[dict] = []
        self._lock = threading.Lock()
        type_name = keys.stream(stream).type_name

        def on_sample(sample):
            with self._lock:
                self.items.append(reg.decode(type_name, sample.payload.to_bytes()))

        self.sub = session.declare_subscriber(keys.data_key(ROBOT, stream), on_sample)

    def wait(self, n: int, timeout: float = 20.0) -> list[dict]:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                if len(self.items) >= n:
                    return list(self.items)
            time.sleep(0.02)
        return list(self.items)


def start(args: list[str]) -> subprocess.Popen:
    return subprocess.Popen(softtwin_cmd(*args), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ))


def stop(p: subprocess.Popen) -> tuple[dict, str]:
    if p.poll() is None:
        p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=30)
    assert p.returncode == 0 and "Traceback" not in err, err
    return json.loads(out.strip().splitlines()[-1]), err


def test_curvature_to_armature_and_mesh_over_zenoh():
    ep_arc, ep_skin = f"tcp/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    common = ["--profile", "flex-finger", "--no-multicast"]
    arc = start(["stage", "arc", *common, "--listen", ep_arc])
    skin = start(["stage", "skin", *common, "--mesh-vertices", "3000", "--listen", ep_skin, "--connect", ep_arc])
    procs = [arc, skin]
    session = None
    try:
        session = open_session(BusConfig(connect=(ep_arc, ep_skin), listen=(), multicast=False))
        reg = msgs.SchemaRegistry.default()
        armatures, meshes = Collect(session, "armature", reg), Collect(session, "mesh", reg)
        pub = StreamPublisher(session, keys.data_key(ROBOT, "camera/radius"), msgs.CURVATURE, reg)
        raw = session.declare_publisher(keys.data_key(ROBOT, "camera/radius"),
                                        encoding=zenoh.Encoding(msgs.zenoh_encoding(msgs.CURVATURE)))
        deadline = time.monotonic() + 30
        while not pub.matched and time.monotonic() < deadline:
            time.sleep(0.05)
        assert pub.matched, "the arc stage never subscribed"
        # wait until the skin stage is subscribed too: a straight pose must come back as a mesh
        probe_t = T0 - 10**9
        while time.monotonic() < deadline and not meshes.items:
            pub.put(curvature(probe_t, STATUS_STRAIGHT))
            probe_t += 100_000_000
            time.sleep(0.2)
        assert meshes.items, "no mesh came back from the skin stage"
        n_arm0, n_mesh0 = len(armatures.items), len(meshes.items)
        sent = [(T0 + 1 * 10**8, STATUS_OK, 0.01), (T0 + 2 * 10**8, STATUS_NO_FIT, 0.0),
                (T0 + 3 * 10**8, STATUS_OK, 0.03), (T0 + 4 * 10**8, STATUS_DEGENERATE, 0.0),
                (T0 + 5 * 10**8, STATUS_STRAIGHT, 0.0), (T0 + 6 * 10**8, STATUS_OK, 0.02)]
        for t, status, k in sent:
            pub.put(curvature(t, status, k))
            raw.put(b"\x00\x01 not a Curvature")
            time.sleep(0.02)
        got = armatures.wait(n_arm0 + 4)[n_arm0:]
        assert [msgs.stamp_to_ns(a["header"]["stamp"]) for a in got] == [t for t, s, _ in sent
                                                                           if s in (STATUS_OK, STATUS_STRAIGHT)]
        ks = [k for _, s, k in sent if s in (STATUS_OK, STATUS_STRAIGHT)]
        for a, k in zip(got, ks):
            tip = np.asarray(a["positions_mm"]).reshape(-1, 3)[list(a["bone_names"]).index("tip")]
            s0, length = PROFILE.actuator.arc_start_mm, PROFILE.actuator.chamber_length_mm
            expect = (s0 + length, 0.0) if k == 0 else (s0 + math.sin(k * length) / k, (1 - math.cos(k * length)) / k)
            assert tip[:2] == pytest.approx(expect, abs=1e-9)
        mesh = meshes.wait(n_mesh0 + 4)[n_mesh0:]
        assert [msgs.stamp_to_ns(m["header"]["stamp"]) for m in mesh] == [msgs.stamp_to_ns(a["header"]["stamp"])
                                                                          for a in got]
        # the latched topology answers a late query; the bent mesh's tip end lies where the arc says
        replies = [r.ok for r in session.get(keys.data_key(ROBOT, "mesh/topology"), timeout=10) if r.ok]
        topo = reg.decode(msgs.MESH_TOPOLOGY, replies[0].payload.to_bytes())
        rest = np.asarray(topo["rest_positions_mm"]).reshape(-1, 3)
        assert topo["vertex_count"] == rest.shape[0] == mesh[0]["vertex_count"]
        axis_end = np.flatnonzero((np.abs(rest[:, 1]) < 1e-6) & (np.abs(rest[:, 2]) < 1e-6)
                                  & (np.abs(rest[:, 0] - PROFILE.actuator.arc_end_mm) < 1e-4))
        assert axis_end.size == 1
        bent = np.asarray(mesh[1]["positions_mm"]).reshape(-1, 3)[axis_end[0]]       # k = 0.03
        assert bent[:2] == pytest.approx((10 + math.sin(3.0) / 0.03, (1 - math.cos(3.0)) / 0.03), abs=1e-3)
    finally:
        if session is not None:
            session.close()
        results = []
        for p in procs:
            try:
                results.append(stop(p))
            except Exception:
                p.kill()
                raise
    arc_summary = results[0][0]["arc"]
    assert arc_summary["no_fit"] == 1 and arc_summary["degenerate"] == 1 and arc_summary["ok"] == 3
    assert arc_summary["decode_errors"] == len(sent) and arc_summary["rejected"] == 0
    assert results[1][0]["skin"]["out"] >= 5


@pytest.mark.parametrize("args,message", [
    (["stage", "arc", "--profile", "bellows-finger"], "stage 'arc' does not exist for bellows-finger"),
    (["stage", "ffnn", "--profile", "flex-finger"], "stage 'ffnn' does not exist for flex-finger"),
    (["stage", "state", "--profile", "flex-finger"], "the state stage needs a model"),
    (["stage", "state", "--profile", "flex-finger", "--model", "missing.onnx"], "missing.onnx not found"),
    (["run", "--profile", "flex-finger", "--source", "serial:/dev/nonexistent-station"],
     "cannot open /dev/nonexistent-station"),
    (["run", "--profile", "flex-finger", "--source", "serial:"], "the source must be sim (the emulated station)"),
    (["stage", "arc", "--profile", "no-such-robot"], "no profile 'no-such-robot'"),
])
def test_cli_garbage_refused_clearly(args, message, capsys, tmp_path, monkeypatch):
    """In this process (`main` returns the exit code; an escaping exception fails the test)."""
    monkeypatch.chdir(tmp_path)
    rc = main([*args, "--duration", "1", "--no-multicast", "--listen", f"tcp/127.0.0.1:{free_port()}"])
    err = capsys.readouterr().err
    assert rc != 0 and message in err, err
    # a pipeline that could not start leaves no stage behind (its diagnostics thread would outlive the session)
    assert not [t.name for t in threading.enumerate() if t.name.startswith("diag-")]


def test_bad_arc_input_refused(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["stage", "arc", "--profile", "flex-finger", "--curvature-from", "markers"])
    assert exc.value.code == 2 and "invalid choice: 'markers'" in capsys.readouterr().err


@pytest.mark.parametrize("args", [
    ["demo", "--profile", "flex-finger", "--duration", "1", "--no-multicast"],
    ["dataset", "--profile", "flex-finger", "-o", "never.npz", "-n", "5"],
    ["emulate-board", "--profile", "flex-finger", "--link", "never-board"],
])
def test_bellows_only_commands_refuse_the_finger(args, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rc = main(args)
    err = capsys.readouterr().err
    assert rc != 0 and "flex-finger" in err and "bellows" in err and not list(tmp_path.iterdir()), err
