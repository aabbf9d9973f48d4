"""TLS links, user/password authentication and access control through a real `softtwin router`.

One router per module listens on `tls/127.0.0.1:P` with a CA, a user/password file and the
softtwin policy (`softtwin.pipeline.policy.softtwin_policy`); every node is a client of it with its
own `--zenoh-config` file. Certificates and passwords are made by the test (openssl CLI).
"""

from __future__ import annotations

import json
import secrets
import subprocess
import time
from pathlib import Path

import pytest
import zenoh
from netns_hosts import HostProcess

from softtwin import keys
from softtwin.bus.certs import OPENSSL, make_ca, make_leaf
from softtwin.bus.ports import free_port
from softtwin.bus.publisher import StreamPublisher
from softtwin.bus.security import (
    NodeSecurity,
    TlsFiles,
    node_config,
    write_config,
    write_dictionary,
)
from softtwin.bus.session import BusConfig, BusConfigError, open_session
from softtwin.msgs import SchemaRegistry
from softtwin.pipeline.policy import softtwin_policy
from st_helpers import softtwin_cmd

pytestmark = [pytest.mark.e2e, pytest.mark.skipif(OPENSSL is None, reason="needs the openssl CLI")]
ROLES = ("robot", "recorder", "gateway", "ffnn", "shape", "skin")
SETTLE_S = 1.5  # time for declarations to reach every node before publishing


class Deployment:
    """The router, its files and a config file per identity."""

    def __init__(self, root: Path) -> None:
        self.root = root
        certs = root / "certs"
        self.ca = make_ca(certs)
        self.server = make_leaf(self.ca, certs, "router", server=True)
        self.wrong_ca = make_ca(certs / "wrong", "another-ca")
        self.passwords = {role: secrets.token_urlsafe(12) for role in ROLES}
        users = write_dictionary(root / "users.txt", self.passwords)
        self.endpoint = f"tls/127.0.0.1:{free_port()}"
        router_conf = node_config(NodeSecurity(
            "router", listen=(self.endpoint,), tls=TlsFiles(self.ca.certificate, self.server.certificate,
                                                            self.server.private_key),
            dictionary_file=users, policy=softtwin_policy()))
        self.router_file = write_config(root / "router.json5", router_conf)
        self.router = HostProcess(subprocess.Popen(softtwin_cmd("router", "--zenoh-config", str(self.router_file)),
                                                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True),
                                  "router")
        self.router.wait_line("out", "listening on tls/", timeout=60)

    def client_file(self, name: str, user: str | None = None, password: str | None = None,
                    ca: Path | None = None, mode: str = "client") -> Path:
        """A node's config: `user` defaults to `name` with its right password; ca=None: the test CA."""
        user = name if user is None and name in self.passwords else user
        if password is None and user is not None:
            password = self.passwords.get(user, "no-such-user-password")
        conf = node_config(NodeSecurity(mode, connect=(self.endpoint,), tls=TlsFiles(ca or self.ca.certificate),
                                        user=user, password=password))
        return write_config(self.root / f"{name}.json5", conf)

    def session(self, name: str, **kwargs) -> zenoh.Session:
        return open_session(BusConfig(mode=None, multicast=None, multicast_interface=None,
                                      zenoh_config=self.client_file(name, **kwargs)))


@pytest.fixture(scope="module")
def dep(tmp_path_factory):
    d = Deployment(tmp_path_factory.mktemp("security"))
    yield d
    d.router.stop()


class Collector:
    """A subscriber that keeps (key, payload) of what arrives."""

    def __init__(self, session: zenoh.Session, keyexpr: str) -> None:
        self.got: list[tuple[str, bytes]] = []
        self.sub = session.declare_subscriber(keyexpr, lambda s: self.got.append((str(s.key_expr),
                                                                                   s.payload.to_bytes())))

    def keys(self) -> set[str]:
        return {k for k, _ in self.got}


def _wait(cond, timeout_s: float = 20.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.05)
    return cond()


def test_tls_client_with_the_ca_joins_one_with_a_wrong_or_no_ca_is_refused(dep):
    rec = dep.session("recorder")
    robot = dep.session("robot")
    seen = Collector(rec, keys.ALL_DATA)
    key = keys.data_key("f1", "sensors/raw")
    pub = robot.declare_publisher(key)
    assert _wait(lambda: pub.matching_status.matching), "the right CA: the robot never matched the recorder"
    pub.put(b"with-the-ca")
    assert _wait(lambda: (key, b"with-the-ca") in seen.got)

    for wrong in (dep.wrong_ca.certificate, dep.server.certificate):
        with pytest.raises(BusConfigError, match="cannot open a Zenoh session"):
            dep.session("robot", ca=wrong)
    # a peer with the wrong CA opens (peers retry in the background) but never gets through
    peer = dep.session("robot", ca=dep.wrong_ca.certificate, mode="peer")
    peer_seen = Collector(peer, keys.ALL_DATA)
    peer.put(key, b"wrong-ca-peer")
    replies = list(peer.get(keys.control_key("recorder", "status"), timeout=1.0))
    time.sleep(SETTLE_S)
    pub.put(b"after")
    assert _wait(lambda: (key, b"after") in seen.got)
    assert (key, b"wrong-ca-peer") not in seen.got
    assert peer_seen.got == [(key, b"wrong-ca-peer")]  # only its own local put, nothing from the router
    assert replies == []
    for s in (peer, robot, rec):
        s.close()


def test_a_softtwin_command_without_credentials_or_a_wrong_password_is_refused_clearly(dep, tmp_path):
    cases = {"nothing": {"user": None, "password": None}, "wrong": {"user": "recorder", "password": "not-it"},
             "unknown": {"user": "intruder", "password": "whatever"}}
    procs = {}
    for case, creds in cases.items():  # in parallel: each start imports softtwin (seconds on a loaded machine)
        conf = dep.client_file(f"bad-{case}", **creds)
        procs[case] = subprocess.Popen(softtwin_cmd("record", "-o", str(tmp_path / f"{case}.mcap"),
                                                    "--zenoh-config", str(conf)),
                                       stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    for case, proc in procs.items():
        _, err = proc.communicate(timeout=90)
        assert proc.returncode != 0, f"{case}: recorded without being let in"
        assert "Traceback" not in err
        assert "cannot open a Zenoh session" in err, err
        assert not list(tmp_path.glob(f"{case}*")), f"{case}: left a file"
    good = dep.session("recorder")
    good.close()


def _marker_msg(i: int) -> dict:
    import numpy as np
    t_ns = time.time_ns()
    return {"header": {"stamp": {"sec": t_ns // 1_000_000_000, "nanosec": t_ns % 1_000_000_000}, "frame_id": "base"},
            "source": "ffnn", "units": "mm", "dims": 2, "ids": np.arange(6, dtype=np.uint32),
            "positions": np.array([0, 0, 0, 10, 1, 20, 3, 30, 6, 40, 10, 50], dtype=np.float64) + 0.01 * i}


def test_access_control_only_allowed_publishers_reach_the_pipeline_and_readers_see_only_their_streams(dep, tmp_path):
    registry = SchemaRegistry.default()
    out = tmp_path / "all.mcap"
    rec = HostProcess(subprocess.Popen(
        softtwin_cmd("record", "-o", str(out), "--zenoh-config", str(dep.client_file("recorder"))),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True), "record")
    shape = HostProcess(subprocess.Popen(
        softtwin_cmd("stage", "shape", "--robot", "f1", "--zenoh-config", str(dep.client_file("shape"))),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True), "shape")
    sessions = {name: dep.session(name) for name in ("ffnn", "robot", "gateway")}
    try:
        rec.wait_line("err", "Ctrl-C to stop", timeout=60)
        shape.wait_line("err", "Ctrl-C to stop", timeout=60)
        gw = sessions["gateway"]
        gw_arm = Collector(gw, f"{keys.ROOT}/*/armature")
        gw_all = Collector(gw, keys.ALL_DATA)
        markers, raw = keys.data_key("f1", "markers"), keys.data_key("f1", "sensors/raw")
        gw_raw, gw_markers = Collector(gw, raw), Collector(gw, markers)
        allowed = StreamPublisher(sessions["ffnn"], markers, keys.stream("markers").type_name, registry)
        robot_raw = StreamPublisher(sessions["robot"], raw, keys.stream("sensors/raw").type_name, registry)
        assert _wait(lambda: allowed.matched and robot_raw.matched, 60), "allowed publishers never matched"
        intruders = {(name, key): sessions[name].declare_publisher(key)
                     for name in ("gateway", "robot") for key in (markers, raw) if (name, key) != ("robot", raw)}
        time.sleep(SETTLE_S)
        n = 20
        for i in range(n):
            allowed.put(_marker_msg(i))
            robot_raw.put({"header": _marker_msg(i)["header"], "source": "robot", "sample_index": i,
                           "channel_names": ["s0"], "units": ["count"], "values": [float(i)]})
            for (name, key), pub in intruders.items():
                pub.put(f"intruder-{name}".encode())
            time.sleep(0.01)
        armature = keys.data_key("f1", "armature")
        assert _wait(lambda: sum(k == armature for k, _ in gw_arm.got) >= n, 30), \
            f"gateway got {len(gw_arm.got)} armatures of {n}"
        time.sleep(SETTLE_S)
    finally:
        summary = shape.stop()
        rec_summary = rec.stop()
        for s in sessions.values():
            s.close()
    assert summary["shape"]["in"] == n, summary              # the stage saw the allowed markers only
    assert gw_raw.got == [] or {p for _, p in gw_raw.got} == {b"intruder-gateway"}, gw_raw.got[:3]
    assert {p for _, p in gw_markers.got} <= {b"intruder-gateway"}, gw_markers.got[:3]
    assert gw_all.keys() <= {armature} | {k for (name, k) in intruders if name == "gateway"}, gw_all.keys()
    assert all(p.startswith(b"intruder-gateway") for k, p in gw_all.got if k != armature)  # its own, locally
    from mcap.reader import make_reader
    with open(out, "rb") as f:
        topics = {}
        for _, channel, message in make_reader(f).iter_messages():
            topics.setdefault(channel.topic, []).append(message.data)
    assert rec_summary["dropped"] == 0
    assert len(topics[markers]) == n and len(topics[raw]) == n
    assert not any(d.startswith(b"intruder-") for data in topics.values() for d in data)
    for stream in ("spline", "armature", "diag/shape"):
        assert topics.get(keys.data_key("f1", stream)), f"the recorder missed {stream}: {sorted(topics)}"
    assert json.dumps(sorted(topics))  # every recorded topic is a plain string key


def test_latched_state_reaches_a_recorder_started_later_through_the_policy(dep, tmp_path):
    """The skin stage's latched mesh topology answers the recorder's start-up query: the query may
    reach a publisher and its reply comes back, under default deny."""
    skin = HostProcess(subprocess.Popen(
        softtwin_cmd("stage", "skin", "--robot", "f1", "--mesh-vertices", "2000",
                     "--zenoh-config", str(dep.client_file("skin"))),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True), "skin")
    out = tmp_path / "late.mcap"
    try:
        skin.wait_line("err", "Ctrl-C to stop", timeout=60)
        time.sleep(SETTLE_S)
        rec = HostProcess(subprocess.Popen(
            softtwin_cmd("record", "-o", str(out), "--zenoh-config", str(dep.client_file("recorder"))),
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True), "record")
        rec.wait_line("err", "Ctrl-C to stop", timeout=60)
        time.sleep(SETTLE_S)
        rec.stop()
    finally:
        skin.stop()
    from mcap.reader import make_reader
    with open(out, "rb") as f:
        topics = {channel.topic for _, channel, _ in make_reader(f).iter_messages()}
    assert keys.data_key("f1", "mesh/topology") in topics, topics


MOSQUITTO = Path("/usr/sbin/mosquitto")


@pytest.mark.skipif(not MOSQUITTO.exists(), reason="needs Debian's mosquitto")
def test_the_real_gateway_under_its_identity_forwards_armatures_and_nothing_denied_reaches_it(dep, tmp_path):
    port = free_port()
    conf = tmp_path / "mosquitto.conf"
    conf.write_text(f"user root\npersistence false\nallow_anonymous true\nlistener {port} 127.0.0.1\n")
    broker = subprocess.Popen([str(MOSQUITTO), "-c", str(conf)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    registry = SchemaRegistry.default()
    armature = keys.data_key("f1", "armature")
    sessions = {name: dep.session(name) for name in ("shape", "robot")}
    gw = HostProcess(subprocess.Popen(
        softtwin_cmd("gateway", "--broker", f"mqtt://127.0.0.1:{port}", "--robot", "f1", "--rig-vertices", "2000",
                     "--zenoh-config", str(dep.client_file("gateway"))),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True), "gateway")
    n = 15
    try:
        gw.wait_line("err", "Ctrl-C to stop", timeout=60)
        allowed = StreamPublisher(sessions["shape"], armature, keys.stream("armature").type_name, registry)
        assert _wait(lambda: allowed.matched, 60), "the shape identity never matched the gateway"
        intruder = sessions["robot"].declare_publisher(armature,
                                                       encoding="application/cdr;" + keys.stream("armature").type_name)
        time.sleep(SETTLE_S)
        for i in range(n):
            allowed.put(_armature_msg(i))
            intruder.put(b"robot-armature")
            time.sleep(0.03)
        time.sleep(SETTLE_S)
    finally:
        summary = gw.stop()
        for s in sessions.values():
            s.close()
        broker.kill()
        broker.wait(timeout=10)
    assert summary["robots"]["f1"]["in"] == n, summary       # only the shape identity's armatures arrived
    assert summary["robots"]["f1"]["undecodable"] == 0, summary


def _armature_msg(i: int) -> dict:
    """A valid armature of the bellows finger, every bone rotated a little more each time."""
    import numpy as np

    from softtwin.msgs import header
    from softtwin.profiles import load_profile
    from softtwin.shape.stage import armature_message
    profile = load_profile("bellows-finger")
    n = len(profile.bone_names)
    angle = 0.01 * i
    q = np.tile([0.0, 0.0, np.sin(angle / 2), np.cos(angle / 2)], (n, 1))
    return armature_message(header(time.time_ns(), "base"), profile, np.zeros((n, 3)), q)
