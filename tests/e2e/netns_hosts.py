"""Test hosts on one machine: network namespaces joined by veth links to a switch.

Not a test: a harness the multi-host tests share (router across hosts, faults,
security). Each `HostNetwork` builds, under names unique to one run so parallel
runs never clash:

- a "switch" namespace holding a Linux bridge (kept out of the root namespace,
  so the machine's firewall and interfaces are untouched);
- one namespace per host, its `eth0` a veth whose peer end sits on the bridge,
  address 10.77.0.<n>/24 (n = 2, 3, ... in the order given), loopback up.

Processes start inside a host with `ip netns exec`; a host's link is cut and
restored by putting its switch port down/up (packets are silently lost, as on a
pulled cable: TCP sees no reset) or with netem loss (`set_loss`; needs the
sch_netem kernel module, which some machines lack: `tc` then says "Specified
qdisc kind is unknown" and NetnsError is raised; `cut` needs nothing extra). `close()` (also on error,
via the context manager) kills every process it started and deletes every
namespace it made; `stray_namespaces()` lets a test check nothing is left.
Namespace names carry the creating process's pid, so a new run deletes those
of runs killed outright (`remove_stale()`) and never those of a live one.

Needs root (or CAP_SYS_ADMIN + CAP_NET_ADMIN) and iproute2: `netns_unavailable()`
says why not, so tests can `pytest.skip(reason)` instead of failing.

Usage:
    with HostNetwork(("robot", "compute", "storage")) as net:
        router = net.start("storage", ["softtwin", "router", "--listen", f"tcp/{net.ip('storage')}:7447"])
        router.wait_line("out", "listening on")
        net.cut("robot"); net.restore("robot")
        router.stop(signal.SIGTERM)
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import threading
import time
import uuid
from dataclasses import dataclass, field

PREFIX = "sth-"  # every namespace this harness makes: sth-<creator pid>-<random>-<host>
SUBNET = "10.77.0"
_HOST_NAME = re.compile(r"^[a-z][a-z0-9]{0,15}$")
_RUN_ID = re.compile(r"^\d+-[0-9a-f]{1,12}$")
_OWNED = re.compile(rf"^{PREFIX}(\d+)-[0-9a-f]+-")


class NetnsError(RuntimeError):
    """An iproute2 command failed while building or changing the test network."""


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    proc = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)
    if check and proc.returncode != 0:
        raise NetnsError(f"ip {' '.join(args)}: {proc.stderr.strip() or proc.returncode}")
    return proc


def netns_unavailable() -> str | None:
    """None when namespaces can be made here, else the reason (for pytest.skip)."""
    if shutil.which("ip") is None:
        return "iproute2 (`ip`) is not installed"
    probe = f"{PREFIX}{os.getpid()}-{uuid.uuid4().hex[:6]}-probe"
    made = _ip("netns", "add", probe, check=False)
    if made.returncode != 0:
        return f"`ip netns add` fails here (needs root or CAP_SYS_ADMIN): {made.stderr.strip()}"
    try:
        veth = _ip("-n", probe, "link", "add", "a0", "type", "veth", "peer", "name", "b0", check=False)
        if veth.returncode != 0:
            return f"cannot create veth links (needs CAP_NET_ADMIN / veth module): {veth.stderr.strip()}"
        bridge = _ip("-n", probe, "link", "add", "br0", "type", "bridge", check=False)
        if bridge.returncode != 0:
            return f"cannot create a bridge (bridge module missing?): {bridge.stderr.strip()}"
    finally:
        _ip("netns", "del", probe, check=False)
    return None


def _namespaces() -> list[str]:
    listed = _ip("netns", "list", check=False).stdout
    return [line.split()[0] for line in listed.splitlines() if line.strip()]


def stray_namespaces(run_id: str) -> list[str]:
    """Namespaces of the run `run_id` still present (empty after a clean close)."""
    return [n for n in _namespaces() if n.startswith(f"{PREFIX}{run_id}-")]


def remove_stale() -> list[str]:
    """Delete the namespaces of runs whose process is gone (a test run killed with SIGKILL).

    Runs still alive, here or in parallel, are left alone: their creator's pid is in the name.
    """
    removed = []
    for name in _namespaces():
        match = _OWNED.match(name)
        if match is None or _alive(int(match.group(1))):
            continue
        _kill_pids_in(name)
        _ip("netns", "del", name, check=False)
        removed.append(name)
    return removed


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


@dataclass(frozen=True)
class Host:
    """One test host: its namespace, address and the switch port of its link."""

    name: str
    netns: str
    ip: str
    port: str  # the veth end on the switch's bridge (cut/restore acts on it)


@dataclass
class HostNetwork:
    """N hosts on one bridge; a context manager that always tears everything down."""

    host_names: tuple[str, ...]
    run_id: str = field(default_factory=lambda: f"{os.getpid()}-{uuid.uuid4().hex[:6]}")
    hosts: dict[str, Host] = field(init=False, default_factory=dict)
    _procs: list[subprocess.Popen] = field(init=False, default_factory=list)
    _made: list[str] = field(init=False, default_factory=list)

    def __post_init__(self) -> None:
        if not self.host_names:
            raise ValueError("a HostNetwork needs at least one host")
        if len(set(self.host_names)) != len(self.host_names):
            raise ValueError(f"host names must be unique: {self.host_names}")
        if len(self.host_names) > 200:
            raise ValueError("at most 200 hosts on one /24")
        for name in self.host_names:
            if not _HOST_NAME.match(name):
                raise ValueError(f"host name {name!r}: lowercase letters/digits, up to 16, starting with a letter")
        if "sw" in self.host_names:
            raise ValueError("host name 'sw' is the switch's")
        if not _RUN_ID.match(self.run_id):
            raise ValueError(f"run_id {self.run_id!r}: <pid>-<hex>, so stale runs can be told from live ones")

    @property
    def switch(self) -> str:
        return f"{PREFIX}{self.run_id}-sw"

    def __enter__(self) -> HostNetwork:
        try:
            self._build()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *_exc) -> None:
        self.close()

    def _add_netns(self, name: str) -> None:
        _ip("netns", "add", name)
        self._made.append(name)
        _ip("-n", name, "link", "set", "lo", "up")

    def _build(self) -> None:
        remove_stale()
        self._add_netns(self.switch)
        _ip("-n", self.switch, "link", "add", "br0", "type", "bridge")
        _ip("-n", self.switch, "link", "set", "br0", "up")
        for i, name in enumerate(self.host_names):
            netns = f"{PREFIX}{self.run_id}-{name}"
            port = f"p{i}"
            self._add_netns(netns)
            _ip("-n", self.switch, "link", "add", port, "type", "veth", "peer", "name", "eth0", "netns", netns)
            _ip("-n", self.switch, "link", "set", port, "master", "br0", "up")
            ip = f"{SUBNET}.{i + 2}"
            _ip("-n", netns, "addr", "add", f"{ip}/24", "dev", "eth0")
            _ip("-n", netns, "link", "set", "eth0", "up")
            self.hosts[name] = Host(name=name, netns=netns, ip=ip, port=port)

    def ip(self, host: str) -> str:
        return self._host(host).ip

    def _host(self, host: str) -> Host:
        try:
            return self.hosts[host]
        except KeyError:
            raise ValueError(f"no host {host!r}; hosts: {', '.join(self.hosts)}") from None

    def command(self, host: str, argv: list[str]) -> list[str]:
        """`argv` wrapped to run inside `host`'s namespace."""
        return ["ip", "netns", "exec", self._host(host).netns, *argv]

    def popen(self, host: str, argv: list[str], **kwargs) -> subprocess.Popen:
        """Start `argv` inside `host`; killed by close() if still running."""
        kwargs.setdefault("env", dict(os.environ))
        proc = subprocess.Popen(self.command(host, argv), **kwargs)
        self._procs.append(proc)
        return proc

    def start(self, host: str, argv: list[str], name: str | None = None) -> HostProcess:
        """Start `argv` inside `host` with its output lines collected (see HostProcess)."""
        proc = HostProcess(self.popen(host, argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True),
                           name or f"{host}:{os.path.basename(argv[0])}")
        return proc

    def run(self, host: str, argv: list[str], timeout: float = 60, **kwargs) -> subprocess.CompletedProcess:
        """Run `argv` inside `host` to completion (output captured as text)."""
        kwargs.setdefault("env", dict(os.environ))
        return subprocess.run(self.command(host, argv), capture_output=True, text=True, timeout=timeout, **kwargs)

    def cut(self, host: str) -> None:
        """Cut `host` off the switch: its packets vanish (no reset), like a pulled cable."""
        _ip("-n", self.switch, "link", "set", self._host(host).port, "down")

    def restore(self, host: str, wait_s: float = 5.0) -> None:
        """Put `host` back on the switch; returns once its eth0 has carrier again."""
        info = self._host(host)
        _ip("-n", self.switch, "link", "set", info.port, "up")
        deadline = time.monotonic() + wait_s
        while "LOWER_UP" not in _ip("-n", info.netns, "-o", "link", "show", "eth0").stdout:
            if time.monotonic() > deadline:
                raise NetnsError(f"{host}: eth0 has no carrier {wait_s} s after the restore")
            time.sleep(0.02)

    def set_loss(self, host: str, loss_percent: float) -> None:
        """Netem loss on `host`'s eth0 (0 removes it); needs the sch_netem module."""
        if not 0 <= loss_percent <= 100:
            raise ValueError(f"loss_percent must be 0..100, got {loss_percent}")
        netns = self._host(host).netns
        if loss_percent == 0:
            subprocess.run(["ip", "netns", "exec", netns, "tc", "qdisc", "del", "dev", "eth0", "root"],
                           capture_output=True, text=True, timeout=30)
            return
        proc = subprocess.run(["ip", "netns", "exec", netns, "tc", "qdisc", "replace", "dev", "eth0", "root",
                               "netem", "loss", f"{loss_percent}%"], capture_output=True, text=True, timeout=30)
        if proc.returncode != 0:
            raise NetnsError(f"tc netem on {host}: {proc.stderr.strip()}")

    def close(self) -> None:
        """Kill what was started (SIGTERM, then SIGKILL), then delete every namespace made."""
        for proc in self._procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for proc in self._procs:
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)
        self._procs.clear()
        for netns in reversed(self._made):
            _kill_pids_in(netns)
            _ip("netns", "del", netns, check=False)
        self._made.clear()
        self.hosts.clear()


class HostProcess:
    """A process in a host whose stdout/stderr lines are collected by threads as they come."""

    def __init__(self, popen: subprocess.Popen, name: str) -> None:
        self.p = popen
        self.name = name
        self.out: list[str] = []
        self.err: list[str] = []
        self._cv = threading.Condition()
        self._threads = [threading.Thread(target=self._pump, args=(popen.stdout, self.out), daemon=True),
                         threading.Thread(target=self._pump, args=(popen.stderr, self.err), daemon=True)]
        for t in self._threads:
            t.start()

    def _pump(self, stream, lines: list[str]) -> None:
        for line in stream:
            with self._cv:
                lines.append(line.rstrip("\n"))
                self._cv.notify_all()

    def wait_line(self, which: str, contains: str, timeout: float = 30.0) -> str:
        """The first line of stdout ("out") or stderr ("err") containing `contains`; AssertionError if none."""
        lines = self.out if which == "out" else self.err
        with self._cv:
            self._cv.wait_for(lambda: any(contains in ln for ln in lines) or self.p.poll() is not None, timeout)
            hit = [ln for ln in lines if contains in ln]
        if not hit:
            raise AssertionError(f"{self.name}: no {contains!r} on std{which} (exit {self.p.poll()})\n"
                                 + "\n".join(self.err[-30:]))
        return hit[0]

    def stop(self, sig: int = signal.SIGINT, timeout: float = 30.0) -> dict | None:
        """Signal, wait, check a clean exit (code 0, no traceback); the last stdout line as JSON if it is."""
        if self.p.poll() is None:
            self.p.send_signal(sig)
        try:
            self.p.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.p.kill()
            self.p.wait()
            raise AssertionError(f"{self.name} did not stop on signal {sig} within {timeout} s") from None
        for t in self._threads:
            t.join(timeout=5)
        err = "\n".join(self.err)
        if self.p.returncode != 0 or "Traceback" in err:
            raise AssertionError(f"{self.name}: exit {self.p.returncode}\n{err[-3000:]}")
        try:
            return json.loads(self.out[-1]) if self.out else None
        except json.JSONDecodeError:
            return None


def _kill_pids_in(netns: str) -> None:
    """Processes left in a namespace (grandchildren) would keep its links alive."""
    pids = _ip("netns", "pids", netns, check=False).stdout.split()
    for pid in pids:
        try:
            os.kill(int(pid), signal.SIGKILL)
        except (ProcessLookupError, ValueError):
            pass
