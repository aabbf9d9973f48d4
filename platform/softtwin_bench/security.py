"""`softtwin bench security`: what TLS, user/password and access control cost through a router.

Two client sessions in this process (one clock, so one-way latency is exact) meet through a
`softtwin router` in its own process, three ways: plain `tcp/`, `tls/` (test CA), and `tls/` with
user/password and the softtwin access-control policy (the robot identity publishing
`sensors/raw`, the recorder identity subscribing to `softtwin/**`). Latency of small samples at a
fixed rate, then throughput of 64 B samples flat out with BLOCK (nothing may be lost).
"""

from __future__ import annotations

import secrets
import signal
import tempfile
from pathlib import Path

import zenoh

from softtwin import keys
from softtwin.bus.certs import make_ca, make_leaf
from softtwin.bus.ports import free_port
from softtwin.bus.security import (
    NodeSecurity,
    TlsFiles,
    node_config,
    write_config,
    write_dictionary,
)
from softtwin.bus.session import BusConfig, open_session
from softtwin.pipeline.policy import softtwin_policy
from softtwin_bench.hop import HopConfig, format_hop, format_ratios, hop_ratios, measure_hop, start_router

CASES = ("tcp", "tls", "tls+auth+acl")


SecurityBenchConfig = HopConfig


def _files(folder: Path, case: str) -> tuple[Path, Path, Path]:
    """(router, publisher, subscriber) config files of one case."""
    endpoint = f"{'tcp' if case == 'tcp' else 'tls'}/127.0.0.1:{free_port()}"
    tls = users = None
    if case != "tcp":
        ca = make_ca(folder / "certs")
        server = make_leaf(ca, folder / "certs", "router", server=True)
        tls = (TlsFiles(ca.certificate, server.certificate, server.private_key), TlsFiles(ca.certificate))
    creds = {"robot": secrets.token_urlsafe(12), "recorder": secrets.token_urlsafe(12)}
    if case == "tls+auth+acl":
        users = write_dictionary(folder / "users.txt", creds)
    router = node_config(NodeSecurity("router", listen=(endpoint,), tls=tls[0] if tls else None,
                                      dictionary_file=users, policy=softtwin_policy() if users else None))
    out = [write_config(folder / f"{case}-router.json5".replace("+", "-"), router)]
    for role in ("robot", "recorder"):
        user = role if users else None
        conf = node_config(NodeSecurity("client", connect=(endpoint,), tls=tls[1] if tls else None, user=user,
                                        password=creds[role] if user else None))
        out.append(write_config(folder / f"{case}-{role}.json5".replace("+", "-"), conf))
    return out[0], out[1], out[2]


def _session(path: Path) -> zenoh.Session:
    return open_session(BusConfig(mode=None, multicast=None, multicast_interface=None, zenoh_config=path))


def run_security_bench(cfg: SecurityBenchConfig) -> dict:
    results: dict = {"config": cfg.as_dict()}
    with tempfile.TemporaryDirectory(prefix="softtwin-bench-security-") as tmp:
        for case in CASES:
            folder = Path(tmp) / case.replace("+", "-")
            folder.mkdir()
            router_file, pub_file, sub_file = _files(folder, case)
            router = start_router("--zenoh-config", str(router_file))
            sessions = []
            try:
                sessions = [_session(pub_file), _session(sub_file)]
                results[case] = measure_hop(sessions[0], sessions[1], keys.data_key("b1", "sensors/raw"), cfg,
                                            match_timeout_s=30.0)
            finally:
                for s in sessions:
                    s.close()
                router.send_signal(signal.SIGTERM)
                router.communicate(timeout=30)
    results["ratios"] = {case: hop_ratios(results[case], results[CASES[0]]) for case in CASES[1:]}
    return results


def format_security_bench(r: dict) -> str:
    c = r["config"]
    lines = [(f"through softtwin router, {c['payload_bytes']} B at {c['rate_hz']:.0f} Hz for {c['seconds']} s, "
              "then 64 B flat out (BLOCK):")]
    lines += [format_hop(name, r[name], 13) for name in CASES]
    if "ratios" in r:
        lines.append(f"ratio to plain {CASES[0]} through the same router, same run:")
        lines += [format_ratios(case, r["ratios"][case], CASES[0], 13) for case in CASES[1:]]
    return "\n".join(lines)
