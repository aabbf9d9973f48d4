"""Throwaway certificates for tests and benchmarks, made with the openssl CLI (never committed):
a CA, a server certificate for 127.0.0.1/localhost, and client certificates whose common name is a
softtwin role (mTLS). Real deployments make theirs as docs/security/README.md shows."""

from __future__ import annotations

import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

OPENSSL = shutil.which("openssl")


def _run(*args: str, cwd: Path) -> None:
    if OPENSSL is None:
        raise RuntimeError("the openssl command is not installed (apt-get install openssl)")
    done = subprocess.run([OPENSSL, *args], cwd=cwd, check=False, capture_output=True, text=True, timeout=60)
    if done.returncode != 0:
        raise RuntimeError(f"openssl {' '.join(args)} failed: {done.stderr.strip()}")


@dataclass(frozen=True)
class Pair:
    certificate: Path
    private_key: Path


def make_ca(folder: Path, name: str = "softtwin-test-ca") -> Pair:
    folder.mkdir(parents=True, exist_ok=True)
    key, cert = folder / f"{name}.key", folder / f"{name}.pem"
    _run("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
         "-keyout", str(key), "-out", str(cert), "-days", "2", "-subj", f"/CN={name}",
         "-addext", "basicConstraints=critical,CA:TRUE", "-addext", "keyUsage=critical,keyCertSign,cRLSign",
         cwd=folder)
    return Pair(cert, key)


def make_leaf(ca: Pair, folder: Path, common_name: str, server: bool) -> Pair:
    """A certificate signed by `ca`; a server one names 127.0.0.1 and localhost."""
    key, csr, cert = (folder / f"{common_name}.key", folder / f"{common_name}.csr", folder / f"{common_name}.pem")
    ext = folder / f"{common_name}.ext"
    usage = "serverAuth" if server else "clientAuth"
    lines = ["basicConstraints=CA:FALSE", "keyUsage=critical,digitalSignature", f"extendedKeyUsage={usage}"]
    if server:
        lines.append("subjectAltName=IP:127.0.0.1,DNS:localhost")
    else:
        lines.append(f"subjectAltName=DNS:{common_name}")
    ext.write_text("\n".join(lines) + "\n")
    _run("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes", "-keyout", str(key),
         "-out", str(csr), "-subj", f"/CN={common_name}", cwd=folder)
    _run("x509", "-req", "-in", str(csr), "-CA", str(ca.certificate), "-CAkey", str(ca.private_key),
         "-CAcreateserial", "-out", str(cert), "-days", "2", "-extfile", str(ext), cwd=folder)
    return Pair(cert, key)
