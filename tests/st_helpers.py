"""Helpers the tests share (a uniquely named module: `conftest` names clash across folders)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from softtwin.bench.ports import free_port


def softtwin_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "softtwin", *args]


def bus_flags(listen: str | None = None, connect: str | None = None) -> list[str]:
    flags = ["--no-multicast"]
    if listen:
        flags += ["--listen", listen]
    else:
        flags += ["--listen", f"tcp/127.0.0.1:{free_port()}"]
    if connect:
        flags += ["--connect", connect]
    return flags


def run_softtwin(*args: str, timeout: float = 120, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(softtwin_cmd(*args), capture_output=True, text=True, timeout=timeout, cwd=cwd,
                          env=dict(os.environ))
