"""Helpers every sub-command shares: logging, signals, versions, clear errors."""

from __future__ import annotations

import logging
import platform
import signal
import socket
import sys
import threading
from importlib.metadata import PackageNotFoundError, version


def setup_logging(verbose: bool) -> None:
    logging.basicConfig(level=logging.DEBUG if verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)


def stop_event_on_signals() -> threading.Event:
    """An event set by SIGINT or SIGTERM, so long-running commands finalize instead of dying."""
    stop = threading.Event()

    def handler(signum, _frame):
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return stop


def serve_until_signal(emulator, banner: str) -> None:
    """Print an emulator's port path (stdout, for scripts) and a banner (stderr), serve until SIGINT or
    SIGTERM, then stop it, so its pty and symlink are gone when the command returns."""
    stop = stop_event_on_signals()
    print(emulator.path, flush=True)
    print(banner, file=sys.stderr, flush=True)
    try:
        while not stop.wait(0.5):
            pass
    finally:
        emulator.stop()


def software_versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for dist in ("softtwin", "eclipse-zenoh", "mcap", "mcap-ros2-support", "numpy"):
        try:
            out[dist] = version(dist)
        except PackageNotFoundError:
            out[dist] = "not installed"
    return out


def host_metadata() -> dict[str, str]:
    return {"host": socket.gethostname(), "platform": platform.platform()}


def fail(message: str, code: int = 2) -> int:
    print(f"softtwin: error: {message}", file=sys.stderr)
    return code
