"""A real mosquitto for the gateway tests: free loopback ports, password file, ACL, TLS listener.

Debian's `/usr/sbin/mosquitto`, started by the test (no init system here). The config is the one
documented in `platform/softtwin/gateway/README.md` (users `gateway` read-write on `softtwin/#`,
`headset` read-only), plus `user root` so it does not drop privileges when the tests run as root.
Certificates are made with the openssl CLI: a CA and a server certificate for 127.0.0.1/localhost.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import time
from pathlib import Path

from softtwin.bus.ports import free_port

MOSQUITTO = "/usr/sbin/mosquitto"
USERS = {"gateway": "gw-secret-1", "headset": "hs-secret-2"}
ACL = """\
# the gateway publishes everything under softtwin/
user gateway
topic readwrite softtwin/#

# headsets only read
user headset
topic read softtwin/#
"""


def available() -> bool:
    return Path(MOSQUITTO).exists() and shutil.which("mosquitto_passwd") is not None \
        and shutil.which("openssl") is not None


def _run(cmd: list[str]) -> None:
    subprocess.run(cmd, check=True, capture_output=True, timeout=60)


def make_certificates(folder: Path) -> dict[str, Path]:
    """A CA and a server certificate (EC P-256) for 127.0.0.1 and localhost."""
    f = {k: folder / k for k in ("ca.key", "ca.crt", "server.key", "server.csr", "server.crt", "san.cnf")}
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    _run(["openssl", "req", "-x509", *ec, "-keyout", str(f["ca.key"]), "-out", str(f["ca.crt"]), "-days", "2",
          "-subj", "/CN=softtwin-test-ca"])
    _run(["openssl", "req", *ec, "-keyout", str(f["server.key"]), "-out", str(f["server.csr"]),
          "-subj", "/CN=localhost"])
    f["san.cnf"].write_text("subjectAltName=IP:127.0.0.1,DNS:localhost\n")
    _run(["openssl", "x509", "-req", "-in", str(f["server.csr"]), "-CA", str(f["ca.crt"]), "-CAkey", str(f["ca.key"]),
          "-CAcreateserial", "-out", str(f["server.crt"]), "-days", "2", "-extfile", str(f["san.cnf"])])
    return f


def wait_port(port: int, timeout_s: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket() as s:
            s.settimeout(0.2)
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return True
        time.sleep(0.02)
    return False


class Mosquitto:
    """One broker process; `kill()` and `start()` again reuse the same ports and files."""

    def __init__(self, folder: Path, tls: bool = True) -> None:
        self.folder = folder
        self.port = free_port()
        self.tls_port = free_port() if tls else None
        self.password_file = folder / "passwd"
        self.acl_file = folder / "acl"
        self.certs = make_certificates(folder) if tls else {}
        self.password_file.write_text("")
        for user, password in USERS.items():
            _run(["mosquitto_passwd", "-b", str(self.password_file), user, password])
        self.acl_file.write_text(ACL)
        for user, password in USERS.items():
            (folder / f"{user}.pass").write_text(password + "\n")
        lines = ["user root", "persistence false", "log_dest stderr", "log_type error", "log_type warning",
                 "set_tcp_nodelay true", "allow_anonymous false", f"password_file {self.password_file}",
                 f"acl_file {self.acl_file}",
                 f"listener {self.port} 127.0.0.1"]
        if tls:
            lines += [f"listener {self.tls_port} 127.0.0.1", f"cafile {self.certs['ca.crt']}",
                      f"certfile {self.certs['server.crt']}", f"keyfile {self.certs['server.key']}"]
        self.config = folder / "mosquitto.conf"
        self.config.write_text("\n".join(lines) + "\n")
        self.proc: subprocess.Popen | None = None
        self.log = folder / "mosquitto.log"

    def pass_file(self, user: str) -> Path:
        return self.folder / f"{user}.pass"

    @property
    def url(self) -> str:
        return f"mqtt://127.0.0.1:{self.port}"

    def start(self) -> None:
        self.proc = subprocess.Popen([MOSQUITTO, "-c", str(self.config)], stdout=subprocess.DEVNULL,
                                     stderr=open(self.log, "ab"), env=dict(os.environ))
        for port in (self.port, self.tls_port):
            if port is not None and not wait_port(port):
                self.kill()
                raise RuntimeError(f"mosquitto did not listen on {port}: {self.log.read_text()[-500:]}")

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=10)
        self.proc = None
