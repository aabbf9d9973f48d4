"""The security helpers: zenoh 1.10 accepts what they build (it refuses unknown keys), garbage is
refused with a clear message, the documented example files load and match the policy."""

from __future__ import annotations

import json
import stat
import subprocess
from pathlib import Path

import pytest
import zenoh

from softtwin.bus.config_file import load_zenoh_config
from softtwin.bus.ports import free_port
from softtwin.bus.security import (
    NodeSecurity,
    Policy,
    Role,
    SecurityConfigError,
    TlsFiles,
    access_control_section,
    node_config,
    stream_pattern,
    tls_section,
    write_config,
    write_dictionary,
)
from softtwin.pipeline.policy import softtwin_policy
from st_helpers import softtwin_cmd

DOCS = Path(__file__).resolve().parents[2] / "docs" / "security"


@pytest.fixture
def files(tmp_path):
    paths = {n: tmp_path / n for n in ("ca.pem", "cert.pem", "key.pem", "users.txt")}
    for p in paths.values():
        p.write_text("placeholder\n")
    return paths


def _zenoh_accepts(conf: dict) -> zenoh.Config:
    return zenoh.Config.from_json5(json.dumps(conf))


def test_policy_sections_are_accepted_by_zenoh_and_cover_the_roles(files):
    policy = softtwin_policy()
    section = access_control_section(policy)
    _zenoh_accepts({"access_control": section})
    assert section["default_permission"] == "deny" and section["enabled"] is True
    assert {p["id"] for p in section["policies"]} == {"robot", "recorder", "gateway", "ffnn", "shape", "skin",
                                                      "footage", "pose", "viz"}
    rule_ids = {r["id"] for r in section["rules"]}
    assert len(rule_ids) == len(section["rules"])
    assert all(set(p["rules"]) <= rule_ids for p in section["policies"])
    gateway = {r["id"]: r for r in section["rules"] if r["id"].startswith("gateway-")}
    assert gateway["gateway-subscribe-egress"]["key_exprs"] == ["softtwin/*/armature", "softtwin/*/diag/gateway"]
    assert "put" not in gateway["gateway-publish-ingress"]["messages"] or \
        gateway["gateway-publish-ingress"]["key_exprs"] == ["softtwin/*/diag/gateway"]
    mtls = access_control_section(softtwin_policy(mtls=True))
    assert all("cert_common_names" in s and "usernames" not in s for s in mtls["subjects"])
    _zenoh_accepts({"access_control": mtls})
    one = access_control_section(softtwin_policy(robot="f1"))
    assert "softtwin/f1/sensors/**" in json.dumps(one) and "softtwin/*/" not in json.dumps(one)


def test_node_configs_are_accepted_by_zenoh(files):
    tls = TlsFiles(files["ca.pem"], files["cert.pem"], files["key.pem"], mtls=True)
    router = node_config(NodeSecurity("router", listen=("tls/127.0.0.1:7447",), tls=tls,
                                      dictionary_file=files["users.txt"], policy=softtwin_policy()))
    client = node_config(NodeSecurity("client", connect=("tls/127.0.0.1:7447",), tls=tls, user="robot",
                                      password="s3cret"))
    for conf in (router, client):
        _zenoh_accepts(conf)
    assert router["transport"]["link"]["tls"]["listen_certificate"] == str(files["cert.pem"])
    assert client["transport"]["link"]["tls"]["connect_private_key"] == str(files["key.pem"])
    assert client["transport"]["auth"]["usrpwd"] == {"user": "robot", "password": "s3cret"}
    assert "listen_certificate" not in tls_section(TlsFiles(files["ca.pem"]), listening=False, connecting=True)


def test_written_files_are_private_and_the_dictionary_is_user_colon_password(tmp_path):
    users = write_dictionary(tmp_path / "users.txt", {"robot": "a", "recorder": "b"})
    conf = write_config(tmp_path / "n.json5", {"mode": "client"})
    assert users.read_text() == "robot:a\nrecorder:b\n"
    for p in (users, conf):
        assert stat.S_IMODE(p.stat().st_mode) == 0o600
    assert load_zenoh_config(conf) is not None


@pytest.mark.parametrize("make, message", [
    (lambda f: Role("Bad Name", publish=("softtwin/x",), usernames=("a",)), "role name"),
    (lambda f: Role("r", publish=("softtwin/x",), usernames=("a:b",)), "identity"),
    (lambda f: Role("r", publish=("softtwin/x",)), "at least one user name"),
    (lambda f: Role("r", usernames=("a",)), "no rights"),
    (lambda f: Role("r", publish=("other/**",), usernames=("a",)), "not under softtwin/"),
    (lambda f: Policy(()), "at least one role"),
    (lambda f: Policy((Role("r", publish=("softtwin/x",), usernames=("a",)),) * 2), "duplicate"),
    (lambda f: TlsFiles(f["ca.pem"], certificate=f["cert.pem"]), "together"),
    (lambda f: TlsFiles(f["ca.pem"].with_name("nope.pem")), "no such file"),
    (lambda f: tls_section(TlsFiles(f["ca.pem"]), listening=True, connecting=False), "listener needs"),
    (lambda f: tls_section(TlsFiles(f["ca.pem"], mtls=True), listening=False, connecting=True), "mutual TLS"),
    (lambda f: NodeSecurity("client", user="u"), "together"),
    (lambda f: NodeSecurity("client", user="u", password="a:b"), "password"),
    (lambda f: NodeSecurity("client", user="u", password=""), "password"),
    (lambda f: NodeSecurity("client", connect=("tls/127.0.0.1:1",)), "tls/ endpoints"),
    (lambda f: NodeSecurity("broker"), "mode"),
    (lambda f: NodeSecurity("router", dictionary_file=f["ca.pem"].with_name("none.txt")), "no such file"),
    (lambda f: write_config(f["ca.pem"].with_name("x.json"), {}), "ends in .json5"),
    (lambda f: write_dictionary(f["ca.pem"].with_name("u.txt"), {}), "at least one user"),
    (lambda f: write_dictionary(f["ca.pem"].with_name("u.txt"), {"robot": "a\nb"}), "password"),
])
def test_garbage_is_refused_clearly(files, make, message):
    with pytest.raises(SecurityConfigError, match=message):
        make(files)


def test_roles_are_found_by_name():
    policy = softtwin_policy()
    assert policy.role("gateway").subscribe == ("softtwin/*/armature", "softtwin/*/diag/gateway")
    assert policy.role("robot").usernames == ("robot",)
    with pytest.raises(SecurityConfigError, match="no role 'headset'"):
        policy.role("headset")


def test_stream_patterns_come_from_the_key_table():
    assert stream_pattern("armature") == "softtwin/*/armature"
    assert stream_pattern("sensors/**", "f1") == "softtwin/f1/sensors/**"
    with pytest.raises(ValueError, match="unknown stream"):
        stream_pattern("armatures")
    with pytest.raises(ValueError):
        stream_pattern("armature", "../x")
    with pytest.raises(ValueError, match="stream family"):
        stream_pattern("Sensors/**")


def test_documented_examples_load_and_match_the_policy():
    examples = sorted(DOCS.glob("*.json5"))
    assert {p.stem for p in examples} >= {"router", "robot", "recorder", "gateway"}
    for path in examples:
        load_zenoh_config(path)  # strict zenoh 1.10 parse: a wrong key fails here
    router = json.loads("".join(ln for ln in (DOCS / "router.json5").read_text().splitlines(True)
                                if not ln.lstrip().startswith("//")))
    assert router["access_control"] == access_control_section(softtwin_policy())


def test_router_with_a_missing_certificate_is_one_clear_error(tmp_path, files):
    conf = node_config(NodeSecurity("router", listen=(f"tls/127.0.0.1:{free_port()}",),
                                    tls=TlsFiles(files["ca.pem"], files["cert.pem"], files["key.pem"])))
    conf["transport"]["link"]["tls"]["listen_certificate"] = str(tmp_path / "gone.pem")
    path = write_config(tmp_path / "router.json5", conf)
    done = subprocess.run(softtwin_cmd("router", "--zenoh-config", str(path)), check=False,
                          capture_output=True, text=True,
                          timeout=60)
    assert done.returncode != 0
    assert "Traceback" not in done.stderr
    assert done.stderr.startswith("softtwin: error:") and len(done.stderr.strip().splitlines()) == 1, done.stderr


def test_bench_security_runs_every_case_and_loses_nothing():
    from softtwin_bench.security import (
        CASES,
        SecurityBenchConfig,
        format_security_bench,
        run_security_bench,
    )
    with pytest.raises(ValueError, match="must be > 0"):
        SecurityBenchConfig(seconds=0)
    with pytest.raises(ValueError, match="--payload"):
        SecurityBenchConfig(payload_bytes=4)
    result = run_security_bench(SecurityBenchConfig(seconds=0.3, rate_hz=200))
    for case in CASES:
        lat, thr = result[case]["latency"], result[case]["throughput"]
        assert lat["received"] == lat["sent"] == 60, (case, lat)
        assert thr["received"] == thr["sent"] > 0, (case, thr)
    assert "tls+auth+acl" in format_security_bench(result)
