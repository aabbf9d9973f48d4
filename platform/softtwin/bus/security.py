"""Zenoh security sections (TLS links, user/password, access control) built from a small typed policy.

Everything here is pure: dataclasses in, plain dicts out, which `write_config`
saves as a JSON5 file for `--zenoh-config`. The keys are those of zenoh 1.10
(measured: `transport/link/tls/{root_ca_certificate, listen_certificate,
listen_private_key, connect_certificate, connect_private_key, enable_mtls}`,
`transport/auth/usrpwd/{user, password, dictionary_file}`, `access_control`
with `rules`, `subjects`, `policies`); zenoh 1.10 refuses unknown keys, and
every rule of the softtwin policy is proven by a test over real links.

Access control runs where links end, so the deployment is a router holding the
policy with every softtwin process a client of it (clients never link to each
other). A role is one identity (a usrpwd user name, or a certificate common
name with mTLS) and the key expressions it may publish, subscribe to (and
query) and serve (control queryables); everything else is denied.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from softtwin import keys
from softtwin.errors import SofttwinError
from softtwin.ids import validate_robot_id

ANY_ROBOT = "*"
_IDENTITY = re.compile(r"[A-Za-z0-9_.-]{1,64}")
_ROLE_NAME = re.compile(r"[a-z0-9_-]{1,64}")

# What each right lets through the router, by direction seen from the router
# (ingress: from the role's link into the router; egress: from the router to it).
# Declarations flow the other way too, so a publisher learns it has subscribers (a
# publisher's matching status) and a latched publisher gets the recorder's start-up query.
# Those two are checked against the declared key expression, and a declaration is let
# through only where a rule's expression includes it (measured: a recorder's `softtwin/**`
# never reached a publisher allowed only `softtwin/*/sensors/**`), so they are allowed on
# every data key: they tell a publisher that someone listens, never what it may send.
# (messages, flows, on the role's own expressions (True) or on every data key (False)).
_PUBLISH = ((("put", "delete", "declare_queryable", "reply"), "ingress", True),
            (("declare_subscriber", "query"), "egress", False))
_SUBSCRIBE = ((("declare_subscriber", "query"), "ingress", True),
              (("put", "delete", "reply", "declare_queryable"), "egress", True))
_SERVE = ((("declare_queryable", "reply"), "ingress", True),
          (("query",), "egress", True))


class SecurityConfigError(SofttwinError, ValueError):
    """A security setting that cannot make a working Zenoh config."""


def stream_pattern(stream_name: str, robot: str = ANY_ROBOT) -> str:
    """`softtwin/<robot>/<stream>` for a stream of the key table (`stream/**` for a family),
    robot `*` meaning any robot."""
    if robot != ANY_ROBOT:
        validate_robot_id(robot)
    family = stream_name.endswith("/**")
    name = stream_name[:-3] if family else stream_name
    if not family:
        keys.stream(name)
    elif not re.fullmatch(r"[a-z0-9_]+(/[a-z0-9_]+)*", name):
        raise keys.InvalidKey(f"invalid stream family {stream_name!r}")
    return f"{keys.ROOT}/{robot}/{stream_name}"


@dataclass(frozen=True)
class Role:
    """One identity and what it may do on the bus."""

    name: str
    publish: tuple[str, ...] = ()
    subscribe: tuple[str, ...] = ()
    serve: tuple[str, ...] = ()
    usernames: tuple[str, ...] = ()
    cert_common_names: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not _ROLE_NAME.fullmatch(self.name):
            raise SecurityConfigError(f"role name {self.name!r}: use 1-64 characters of [a-z0-9_-]")
        for ident in (*self.usernames, *self.cert_common_names):
            if not _IDENTITY.fullmatch(ident):
                raise SecurityConfigError(f"role {self.name}: identity {ident!r} must be 1-64 of [A-Za-z0-9_.-]")
        if not (self.usernames or self.cert_common_names):
            raise SecurityConfigError(f"role {self.name}: give at least one user name or certificate common name")
        if not (self.publish or self.subscribe or self.serve):
            raise SecurityConfigError(f"role {self.name}: no rights at all; leave it out instead")
        for expr in (*self.publish, *self.subscribe, *self.serve):
            if not expr.startswith(f"{keys.ROOT}/") or "//" in expr or expr.endswith("/"):
                raise SecurityConfigError(f"role {self.name}: key expression {expr!r} is not under {keys.ROOT}/")


@dataclass(frozen=True)
class Policy:
    """The roles of a deployment; anything no role allows is denied."""

    roles: tuple[Role, ...]

    def __post_init__(self) -> None:
        names = [r.name for r in self.roles]
        if not names:
            raise SecurityConfigError("a policy needs at least one role")
        if len(set(names)) != len(names):
            raise SecurityConfigError(f"duplicate role names in {names}")

    def role(self, name: str) -> Role:
        for r in self.roles:
            if r.name == name:
                return r
        raise SecurityConfigError(f"no role {name!r}; roles: {', '.join(r.name for r in self.roles)}")


def role_identities(name: str, mtls: bool) -> dict[str, tuple[str, ...]]:
    return {"cert_common_names": (name,)} if mtls else {"usernames": (name,)}


def stage_role(stage: str, inputs: Iterable[str], outputs: Iterable[str], latched: Iterable[str] = (),
               robot: str = ANY_ROBOT, mtls: bool = False) -> Role:
    """A stage reads its input streams and publishes its outputs, its latched state and its diagnostics."""
    publish = [stream_pattern(s, robot) for s in (*outputs, *latched)]
    publish.append(stream_pattern(f"diag/{stage}", robot))
    return Role(stage, publish=tuple(publish), subscribe=tuple(stream_pattern(s, robot) for s in inputs),
                **role_identities(stage, mtls))


def access_control_section(policy: Policy) -> dict:
    """`access_control` of zenoh 1.x: one rule per right and direction, one subject per kind of
    identity (user names and certificate names are separate subjects: a subject with both would
    need both to match), one policy per role; default deny."""
    rules, subjects, policies = [], [], []
    for role in policy.roles:
        rule_ids = []
        for right, exprs in (("publish", role.publish), ("subscribe", role.subscribe), ("serve", role.serve)):
            if not exprs:
                continue
            parts = {"publish": _PUBLISH, "subscribe": _SUBSCRIBE, "serve": _SERVE}[right]
            for messages, flow, own in parts:
                rule_id = f"{role.name}-{right}-{flow}"
                rules.append({"id": rule_id, "messages": list(messages), "flows": [flow],
                              "permission": "allow", "key_exprs": list(exprs) if own else [keys.ALL_DATA]})
                rule_ids.append(rule_id)
        subject_ids = []
        for kind, names in (("usernames", role.usernames), ("cert_common_names", role.cert_common_names)):
            if names:
                subject_ids.append(f"{role.name}-{kind}")
                subjects.append({"id": subject_ids[-1], kind: list(names)})
        policies.append({"id": role.name, "rules": rule_ids, "subjects": subject_ids})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


@dataclass(frozen=True)
class TlsFiles:
    """Certificates of one node: the CA it trusts, and its own certificate and key (a listener
    always needs them; a connecting node only for mutual TLS)."""

    ca: Path
    certificate: Path | None = None
    private_key: Path | None = None
    mtls: bool = False
    verify_name_on_connect: bool = True

    def __post_init__(self) -> None:
        if (self.certificate is None) != (self.private_key is None):
            raise SecurityConfigError("give a TLS certificate and its private key together")
        for path in (self.ca, self.certificate, self.private_key):
            if path is not None and not Path(path).is_file():
                raise SecurityConfigError(f"TLS file {path}: no such file")


def tls_section(tls: TlsFiles, listening: bool, connecting: bool) -> dict:
    """`transport/link/tls` for a node that listens on and/or connects to `tls/` endpoints."""
    section: dict = {"root_ca_certificate": str(tls.ca), "enable_mtls": tls.mtls,
                     "verify_name_on_connect": tls.verify_name_on_connect}
    if listening:
        if tls.certificate is None:
            raise SecurityConfigError("a TLS listener needs its certificate and private key")
        section["listen_certificate"] = str(tls.certificate)
        section["listen_private_key"] = str(tls.private_key)
    if connecting and tls.mtls:
        if tls.certificate is None:
            raise SecurityConfigError("mutual TLS: a connecting node needs its own certificate and key")
        section["connect_certificate"] = str(tls.certificate)
        section["connect_private_key"] = str(tls.private_key)
    return section


@dataclass(frozen=True)
class NodeSecurity:
    """What one node's config file carries: mode, endpoints, TLS, credentials and (router) the policy."""

    mode: str
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    tls: TlsFiles | None = None
    user: str | None = None
    password: str | None = None
    dictionary_file: Path | None = None
    policy: Policy | None = None

    def __post_init__(self) -> None:
        if self.mode not in ("peer", "client", "router"):
            raise SecurityConfigError(f"mode must be peer, client or router, got {self.mode!r}")
        if (self.user is None) != (self.password is None):
            raise SecurityConfigError("give a user name and a password together")
        if self.user is not None and not _IDENTITY.fullmatch(self.user):
            raise SecurityConfigError(f"user name {self.user!r} must be 1-64 of [A-Za-z0-9_.-]")
        if self.password is not None and (not self.password or ":" in self.password or "\n" in self.password):
            raise SecurityConfigError("a password must be non-empty, without ':' or a line break")
        if self.dictionary_file is not None and not Path(self.dictionary_file).is_file():
            raise SecurityConfigError(f"user/password file {self.dictionary_file}: no such file")
        uses_tls = any(e.startswith("tls/") for e in (*self.listen, *self.connect))
        if uses_tls and self.tls is None:
            raise SecurityConfigError("tls/ endpoints need TLS files (at least the CA)")


def node_config(node: NodeSecurity) -> dict:
    """The Zenoh config (as a dict) for one node; write it with `write_config`."""
    conf: dict = {"mode": node.mode, "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
                  "timestamping": {"enabled": True}}
    if node.listen:
        conf["listen"] = {"endpoints": list(node.listen)}
    if node.connect:
        conf["connect"] = {"endpoints": list(node.connect)}
    transport: dict = {}
    if node.tls is not None:
        transport["link"] = {"tls": tls_section(node.tls, bool(node.listen), bool(node.connect))}
    usrpwd: dict = {}
    if node.user is not None:
        usrpwd.update(user=node.user, password=node.password)
    if node.dictionary_file is not None:
        usrpwd["dictionary_file"] = str(node.dictionary_file)
    if usrpwd:
        transport["auth"] = {"usrpwd": usrpwd}
    if transport:
        conf["transport"] = transport
    if node.policy is not None:
        conf["access_control"] = access_control_section(node.policy)
    return conf


def write_config(path: Path, conf: dict) -> Path:
    """Save a config dict as a JSON5 file (JSON is JSON5) readable only by its owner (it may hold a password)."""
    path = Path(path)
    if path.suffix != ".json5":
        raise SecurityConfigError(f"{path}: a Zenoh config file here ends in .json5")
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(json.dumps(conf, indent=2) + "\n")
    return path


def write_dictionary(path: Path, users: Mapping[str, str]) -> Path:
    """The router's `user:password` file (zenoh usrpwd `dictionary_file`), mode 0600."""
    if not users:
        raise SecurityConfigError("a user/password file needs at least one user")
    lines = []
    for user, password in users.items():
        NodeSecurity("client", user=user, password=password)  # same checks as a client's credentials
        lines.append(f"{user}:{password}")
    path = Path(path)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write("\n".join(lines) + "\n")
    return path
