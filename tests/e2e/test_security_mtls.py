"""Mutual TLS: the identity is the client certificate's common name, and the policy keys on it.

A `softtwin router` with `enable_mtls` and `softtwin_policy(mtls=True)`; clients with a
certificate of the test CA join with the rights of their common name, a client without a
certificate or with one of another CA cannot join.
"""

from __future__ import annotations

import subprocess
import time
from pathlib import Path

import pytest
from netns_hosts import HostProcess

from softtwin import keys
from softtwin.bus.certs import OPENSSL, make_ca, make_leaf
from softtwin.bus.ports import free_port
from softtwin.bus.security import (
    NodeSecurity,
    TlsFiles,
    node_config,
    write_config,
)
from softtwin.bus.session import BusConfig, BusConfigError, open_session
from softtwin.pipeline.policy import softtwin_policy
from st_helpers import softtwin_cmd

pytestmark = [pytest.mark.e2e, pytest.mark.skipif(OPENSSL is None, reason="needs the openssl CLI")]


def _wait(cond, timeout_s: float = 20.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and not cond():
        time.sleep(0.05)
    return cond()


def test_mtls_common_names_are_the_identities_of_the_policy(tmp_path):
    certs = tmp_path / "certs"
    ca = make_ca(certs)
    server = make_leaf(ca, certs, "router", server=True)
    leaves = {cn: make_leaf(ca, certs, cn, server=False) for cn in ("robot", "recorder", "gateway")}
    other_ca = make_ca(certs / "other", "other-ca")
    forged = make_leaf(other_ca, certs / "other", "robot", server=False)
    endpoint = f"tls/127.0.0.1:{free_port()}"
    router_file = write_config(tmp_path / "router.json5", node_config(NodeSecurity(
        "router", listen=(endpoint,), tls=TlsFiles(ca.certificate, server.certificate, server.private_key, mtls=True),
        policy=softtwin_policy(mtls=True))))
    router = HostProcess(subprocess.Popen(softtwin_cmd("router", "--zenoh-config", str(router_file)),
                                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True), "router")

    def session(name: str, cert: Path | None, key: Path | None, mtls: bool = True):
        tls = TlsFiles(ca.certificate, cert, key, mtls=mtls)
        path = write_config(tmp_path / f"{name}.json5", node_config(NodeSecurity("client", connect=(endpoint,),
                                                                                 tls=tls)))
        return open_session(BusConfig(mode=None, multicast=None, multicast_interface=None, zenoh_config=path))

    opened = []
    try:
        router.wait_line("out", "listening on tls/", timeout=60)
        for name, cert, key, mtls in (("no-cert", None, None, False),
                                      ("forged", forged.certificate, forged.private_key, True)):
            with pytest.raises(BusConfigError, match="cannot open a Zenoh session"):
                session(name, cert, key, mtls)
        rec, robot, gateway = (session(cn, leaves[cn].certificate, leaves[cn].private_key)
                               for cn in ("recorder", "robot", "gateway"))
        opened += [rec, robot, gateway]
        got, gw_got = [], []
        rec.declare_subscriber(keys.ALL_DATA, lambda s: got.append((str(s.key_expr), s.payload.to_bytes())))
        gateway.declare_subscriber(keys.data_key("f1", "sensors/raw"),
                                   lambda s: gw_got.append(s.payload.to_bytes()))
        raw = keys.data_key("f1", "sensors/raw")
        pub = robot.declare_publisher(raw)
        assert _wait(lambda: pub.matching_status.matching, 30), "robot never matched the recorder"
        time.sleep(1.0)
        gateway.put(raw, b"from-gateway")
        gateway.put(keys.data_key("f1", "armature"), b"gateway-armature")
        pub.put(b"from-robot")
        assert _wait(lambda: (raw, b"from-robot") in got)
        time.sleep(1.0)
    finally:
        for s in opened:
            s.close()
        router.stop()
    assert got == [(raw, b"from-robot")], got
    assert gw_got == [b"from-gateway"]  # its own put, delivered locally; the robot's never reached it
