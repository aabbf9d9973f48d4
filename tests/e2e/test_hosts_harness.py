"""The test-host harness itself: hosts reach each other over the bridge, a cut link drops
packets until restored, and nothing is left behind (also when a build fails)."""

from __future__ import annotations

import subprocess
import sys

import pytest
from netns_hosts import PREFIX, HostNetwork, NetnsError, netns_unavailable, remove_stale, stray_namespaces

pytestmark = pytest.mark.e2e

_REASON = netns_unavailable()
needs_netns = pytest.mark.skipif(_REASON is not None, reason=f"no network namespaces: {_REASON}")

# A one-shot TCP echo: the server accepts one connection and answers what it reads.
_SERVER = """
import socket, sys
s = socket.socket(); s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
s.bind((sys.argv[1], 9099)); s.listen(4); print("ready", flush=True)
while True:
    c, _ = s.accept(); c.sendall(c.recv(64)); c.close()
"""
_CLIENT = """
import socket, sys
try:
    c = socket.create_connection((sys.argv[1], 9099), timeout=float(sys.argv[2]))
    c.sendall(b"hello"); print(c.recv(64).decode())
except OSError as exc:
    print("unreachable", type(exc).__name__, exc)
"""


def _ask(net: HostNetwork, host: str, target_ip: str, timeout_s: float = 3.0) -> str:
    return net.run(host, [sys.executable, "-c", _CLIENT, target_ip, str(timeout_s)]).stdout.strip()


@needs_netns
def test_three_hosts_reach_each_other_cut_and_restore():
    with HostNetwork(("robot", "compute", "storage")) as net:
        run_id = net.run_id
        assert [net.ip(h) for h in ("robot", "compute", "storage")] == ["10.77.0.2", "10.77.0.3", "10.77.0.4"]
        assert len(stray_namespaces(run_id)) == 4  # three hosts + the switch
        server = net.popen("storage", [sys.executable, "-c", _SERVER, net.ip("storage")],
                           stdout=subprocess.PIPE, text=True)
        assert server.stdout.readline().strip() == "ready"
        assert _ask(net, "robot", net.ip("storage")) == "hello"
        assert _ask(net, "compute", net.ip("storage")) == "hello"
        # Hosts are separate machines: the storage host's loopback is not the robot's.
        assert _ask(net, "robot", "127.0.0.1", 1.0).startswith("unreachable")
        net.cut("robot")
        assert _ask(net, "robot", net.ip("storage"), 1.0).startswith("unreachable")
        assert _ask(net, "compute", net.ip("storage")) == "hello"  # only the robot's link is cut
        net.restore("robot")
        assert _ask(net, "robot", net.ip("storage")) == "hello"
    assert server.poll() is not None  # close() ended what it started
    assert stray_namespaces(run_id) == []


@needs_netns
def test_failed_build_leaves_nothing_and_bad_names_are_refused():
    net = HostNetwork(("robot",))
    net.host_names = ("robot", "robot")  # a duplicate makes the second `ip netns add` fail mid-build
    with pytest.raises(NetnsError, match="netns add"):
        with net:
            pass
    assert stray_namespaces(net.run_id) == []
    with pytest.raises(ValueError, match="unique"):
        HostNetwork(("a", "a"))
    with pytest.raises(ValueError, match="host name"):
        HostNetwork(("Robot-1",))
    with pytest.raises(ValueError, match="no host 'nope'"):
        with HostNetwork(("robot",)) as ok:
            ok.ip("nope")


@needs_netns
def test_stale_namespaces_of_dead_runs_are_removed_live_ones_kept():
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    dead_pid = int(dead.stdout)
    with HostNetwork(("robot",)) as live:  # a live run of this process: must survive
        stale = f"{PREFIX}{dead_pid}-abc123-robot"
        subprocess.run(["ip", "netns", "add", stale], check=True)
        try:
            assert stale in remove_stale()
            assert stray_namespaces(f"{dead_pid}-abc123") == []
            assert len(stray_namespaces(live.run_id)) == 2
        finally:
            subprocess.run(["ip", "netns", "del", stale], capture_output=True)
