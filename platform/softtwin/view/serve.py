"""Where `softtwin view` sends its Rerun stream: an .rrd file, a web viewer served on loopback, a native viewer.

`rr.serve_grpc` / `rr.serve_web_viewer` (Rerun 0.41) bind every interface and take no bind
address, so the web viewer is served by the `rerun` CLI instead (`--serve-web --bind
127.0.0.1`): its own process in its own process group (killing the Python `rerun` shim alone
leaves its Rust child running), ended as a group on exit. The recording stream connects to that
server's gRPC proxy like any SDK client; the server buffers the data for browsers that connect
late.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.parse
from dataclasses import dataclass
from pathlib import Path

from softtwin.bus.ports import free_port
from softtwin.errors import ConfigError, SofttwinError

LOOPBACK = "127.0.0.1"


class ViewerSinkError(SofttwinError, RuntimeError):
    """A sink that cannot be opened (no display, no viewer binary, a port in use), said for a person."""


def rerun_executable() -> str | None:
    """The `rerun` binary shipped with rerun-sdk (the Rust one, not the Python shim), else the venv's `rerun`
    beside this interpreter; never PATH, which the README's `.venv/bin/python -m pytest` does not extend."""
    try:
        # lazy: pulls in rerun_cli
        import rerun_cli

        exe = Path(rerun_cli.__file__).parent / "rerun"
        if exe.is_file() and os.access(exe, os.X_OK):
            return str(exe)
    except ImportError:
        pass
    beside = Path(sys.executable).parent / "rerun"
    return str(beside) if beside.is_file() and os.access(beside, os.X_OK) else None


def _port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind((LOOPBACK, port))
        except OSError:
            return False
    return True


def _answers(port: int) -> bool:
    try:
        with socket.create_connection((LOOPBACK, port), timeout=0.2):
            return True
    except OSError:
        return False


@dataclass(frozen=True)
class ServeConfig:
    """Ports of the served viewer (0: a free port is picked) and the server's buffer for late browsers."""

    grpc_port: int = 9876
    web_port: int = 9090
    server_memory_limit: str = "25%"
    startup_timeout_s: float = 20.0
    nice: int = 0  # the server's niceness (live viewing: best effort beside the pipeline)

    def __post_init__(self) -> None:
        for name, port in (("--grpc-port", self.grpc_port), ("--web-port", self.web_port)):
            if not 0 <= port <= 65535:
                raise ConfigError(f"{name} must be in 0..65535, got {port}")
        if self.grpc_port and self.grpc_port == self.web_port:
            raise ConfigError("--grpc-port and --web-port must differ")
        if self.startup_timeout_s <= 0:
            raise ConfigError("startup timeout must be positive")
        if not 0 <= self.nice <= 19:
            raise ConfigError(f"niceness must be in 0..19, got {self.nice}")


class WebViewerServer:
    """`rerun --serve-web --bind 127.0.0.1` in its own process group: gRPC proxy + web viewer on loopback."""

    def __init__(self, config: ServeConfig) -> None:

        self.config = config
        self.grpc_port = config.grpc_port or free_port()
        self.web_port = config.web_port or free_port()
        while self.web_port == self.grpc_port:
            self.web_port = free_port()
        self._proc: subprocess.Popen | None = None
        self._log = None

    @property
    def grpc_url(self) -> str:
        return f"rerun+http://{LOOPBACK}:{self.grpc_port}/proxy"

    @property
    def web_url(self) -> str:
        return f"http://{LOOPBACK}:{self.web_port}/?url={urllib.parse.quote(self.grpc_url, safe='')}"

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None

    def start(self) -> "WebViewerServer":
        exe = rerun_executable()
        if exe is None:
            raise ViewerSinkError("the rerun viewer binary is not installed (pip install rerun-sdk)")
        for flag, port in (("--grpc-port", self.grpc_port), ("--web-port", self.web_port)):
            if not _port_free(port):
                raise ViewerSinkError(f"port {port} on {LOOPBACK} is in use: pick another with {flag} (0: any free)")
        self._log = tempfile.TemporaryFile()
        self._proc = subprocess.Popen(
            [exe, "--serve-web", "--bind", LOOPBACK, "--port", str(self.grpc_port),
             "--web-viewer-port", str(self.web_port), "--server-memory-limit", self.config.server_memory_limit],
            stdin=subprocess.DEVNULL, stdout=self._log, stderr=self._log, start_new_session=True,
            preexec_fn=(lambda: os.nice(self.config.nice)) if self.config.nice else None)
        deadline = time.monotonic() + self.config.startup_timeout_s
        while not (_answers(self.grpc_port) and _answers(self.web_port)):
            if self._proc.poll() is not None:
                tail = self._tail()
                self.stop()
                raise ViewerSinkError(f"the rerun server exited with {self._proc.returncode}: {tail}")
            if time.monotonic() > deadline:
                self.stop()
                raise ViewerSinkError(f"the rerun server did not answer on ports {self.grpc_port}/{self.web_port} "
                                      f"within {self.config.startup_timeout_s:g} s")
            time.sleep(0.05)
        return self

    def alive(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def _tail(self) -> str:
        if self._log is None:
            return ""
        self._log.seek(0)
        lines = [ln for ln in self._log.read().decode(errors="replace").splitlines() if ln.strip()]
        return lines[-1][-300:] if lines else "(no output)"

    def stop(self) -> None:
        """End the server's whole process group (the shim's Rust child too); SIGKILL what does not go."""
        if self._proc is not None:
            end_process_group(self._proc)
        if self._log is not None:
            self._log.close()
            self._log = None

    def __enter__(self) -> "WebViewerServer":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def end_process_group(proc: subprocess.Popen, term_wait_s: float = 5.0) -> None:
    """SIGTERM the group led by `proc`, wait until every member is gone, SIGKILL after `term_wait_s`."""
    try:
        os.killpg(proc.pid, signal.SIGTERM)
    except ProcessLookupError:
        proc.poll()
        return
    deadline = time.monotonic() + term_wait_s
    while True:
        proc.poll()  # reap the leader, else its zombie keeps the group alive
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            return
        if time.monotonic() > deadline:
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            proc.wait(timeout=5)
            return
        time.sleep(0.05)


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def open_stream(*, save: Path | None, grpc_url: str | None, recording_id: str | None = None,
                profile: str | None = None, robots: tuple[str, ...] = ()):
    """A RecordingStream with the blueprint, writing to `save` and/or the served viewer at `grpc_url`;
    with neither, a spawned native viewer. `recording_id`: the session id of a recording, so that
    files made from the same session (`view --save`, `compare`'s errors) merge in one viewer.
    Raises ViewerSinkError with a message for a person."""
    # lazy: pulls in rerun
    import rerun as rr

    # lazy: pulls in PIL, pyarrow, rerun
    from softtwin.view.blueprint import APP_ID, blueprint_for

    rec = rr.RecordingStream(APP_ID, recording_id=recording_id) if recording_id else rr.RecordingStream(APP_ID)
    blueprint = blueprint_for(profile, robots)
    if save is not None and save.parent and not save.parent.exists():
        raise ViewerSinkError(f"{save.parent}: no such directory")
    if save is None and grpc_url is None:
        if not has_display():
            raise ViewerSinkError("no display to spawn the native Rerun viewer on (DISPLAY/WAYLAND_DISPLAY unset): "
                                  "use --save OUT.rrd or --serve")
        if rerun_executable() is None:
            raise ViewerSinkError("the rerun viewer binary is not installed: use --save OUT.rrd")
        try:
            rec.spawn(default_blueprint=blueprint)
        except Exception as exc:
            raise ViewerSinkError(f"cannot spawn the Rerun viewer: {exc}") from None
        return rec
    sinks = []
    if save is not None:
        sinks.append(rr.FileSink(str(save)))
    if grpc_url is not None:
        sinks.append(rr.GrpcSink(grpc_url))
    try:
        rec.set_sinks(*sinks, default_blueprint=blueprint)
    except Exception as exc:
        raise ViewerSinkError(f"cannot write {save}: {exc}" if save is not None else f"cannot connect: {exc}") from None
    return rec
