"""The whole chain into the browser: `softtwin run` (virtual actuator) -> Zenoh -> `softtwin gateway
--websocket` (a real mosquitto beside it) -> the WebXR page in headless Chromium. Separate processes
on loopback, multicast off, free ports."""

from __future__ import annotations

import shutil
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from headset_helpers import bones_differ, chromium_page, decode_png, mesh_region_change

from softtwin.bus.ports import free_port
from st_helpers import softtwin_cmd

pytestmark = pytest.mark.e2e
ROBOT = "hx1"


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    from softtwin.pipeline.model_setup import ensure_model
    from softtwin.profiles import load_profile

    path = tmp_path_factory.mktemp("model") / "m.onnx"
    model_path, _ = ensure_model(load_profile("bellows-finger"), path, n=300, say=lambda m: None)
    return model_path


class Proc:
    """A child process with its output in a file (read on failure)."""

    def __init__(self, cmd: list[str], log: Path) -> None:
        self.log = log
        self._out = log.open("wb")
        self.p = subprocess.Popen(cmd, stdout=self._out, stderr=subprocess.STDOUT)

    def text(self) -> str:
        return self.log.read_text(errors="replace")

    def stop(self) -> int:
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGINT)
            try:
                self.p.wait(15)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait(5)
        self._out.close()
        return self.p.returncode


def test_run_gateway_websocket_page(tmp_path, model):
    mosquitto = shutil.which("mosquitto") or "/usr/sbin/mosquitto"
    if not Path(mosquitto).exists():
        pytest.skip("mosquitto is not installed (apt-get install mosquitto): the gateway needs a broker")
    mqtt_port, ws_port, zenoh_port = free_port(), free_port(), free_port()
    conf = tmp_path / "mosquitto.conf"
    conf.write_text(f"listener {mqtt_port} 127.0.0.1\nallow_anonymous true\npersistence false\nuser root\n")
    endpoint = f"tcp/127.0.0.1:{zenoh_port}"
    procs: list[Proc] = []
    try:
        procs.append(Proc([mosquitto, "-c", str(conf)], tmp_path / "mosquitto.log"))
        procs.append(Proc(softtwin_cmd("run", "--robot", ROBOT, "--model", str(model), "--camera-fps", "0",
                                       "--mesh-vertices", "500", "--seed", "3", "--duration", "120",
                                       "--no-multicast", "--listen", endpoint), tmp_path / "run.log"))
        gateway = Proc(softtwin_cmd("gateway", "--broker", f"mqtt://127.0.0.1:{mqtt_port}", "--robot", ROBOT,
                                    "--websocket", str(ws_port), "--rig-vertices", "4000", "--duration", "120",
                                    "--no-multicast", "--connect", endpoint, "--listen",
                                    f"tcp/127.0.0.1:{free_port()}"), tmp_path / "gateway.log")
        procs.append(gateway)
        with chromium_page() as page:
            url = f"http://127.0.0.1:{ws_port}/?alpha=1"
            deadline = time.monotonic() + 60
            while True:  # the gateway binds its port after start-up
                try:
                    page.goto(url, timeout=5_000)
                    break
                except Exception:
                    if time.monotonic() > deadline or gateway.p.poll() is not None:
                        raise AssertionError("the gateway's page never came up:\n" + gateway.text()) from None
                    time.sleep(0.5)
            page.wait_for_function("window.softtwinStats && window.softtwinStats.connected", timeout=30_000)
            page.wait_for_function("window.softtwinStats.rigLoaded && window.softtwinStats.poses >= 5",
                                   timeout=60_000)
            stats = page.evaluate("window.softtwinStats")
            assert stats["robot"] == ROBOT and stats["gatewayState"] == "online"
            bones_a = page.evaluate("window.softtwinBones()")
            shot_a = decode_png(page.screenshot())
            poses_a = stats["poses"]
            # the virtual actuator changes its pressure set point every 0.7-4 s: wait for a bend
            moved, changed = False, 0.0
            end = time.monotonic() + 60
            while time.monotonic() < end:
                page.wait_for_timeout(250)
                bones_b = page.evaluate("window.softtwinBones()")
                if bones_differ(bones_a, bones_b, atol=0.02):
                    shot_b = decode_png(page.screenshot())
                    changed, pixels_a, pixels_b = mesh_region_change(shot_a, shot_b)
                    if changed > 0.05:
                        moved = True
                        break
            stats = page.evaluate("window.softtwinStats")
            assert moved, f"the mesh did not visibly move in 60 s (changed {changed:.1%}); stats {stats}"
            assert pixels_a > 2000 and pixels_b > 2000
            assert stats["poses"] > poses_a and stats["badMessages"] == 0 and stats["unknownBones"] == 0
            assert np.isfinite([v for b in bones_b.values() for v in (*b["p"], *b["q"])]).all()
            assert not page.errors, page.errors
        assert gateway.p.poll() is None, "the gateway exited:\n" + gateway.text()
    finally:
        codes = [p.stop() for p in reversed(procs)]
    assert codes[0] == 0, "the gateway did not stop cleanly on SIGINT:\n" + procs[-1].text()
