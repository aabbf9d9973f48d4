"""Rerun's own web viewer (the package's `rerun --serve-web`, Debian's Chromium through Playwright) on a
demo recording converted by `softtwin view`: the twin is framed inside the 3D view and its markers show."""

from __future__ import annotations

import socket
import subprocess
import time
import urllib.parse
from pathlib import Path

import numpy as np
import pytest

from softtwin.bus.ports import free_port
from softtwin.cli.main import main
from st_helpers import RERUN

pytestmark = pytest.mark.skipif(RERUN is None, reason="the rerun CLI is not installed")

CHROMIUM = Path("/usr/bin/chromium")
# SwiftShader through ANGLE: the WebGL2 that Rerun's renderer needs, without a GPU
FLAGS = ["--no-sandbox", "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
         "--ignore-gpu-blocklist", "--disable-background-networking", "--disable-component-update"]
GIVE_UP_S = 240  # the wasm bundle and the data take 20-60 s under SwiftShader on a loaded machine


def twin_view_region(img: np.ndarray, background) -> tuple[int, int, int, int] | None:
    """(x0, y0, x1, y1) of the upper 3D view: the top-most large area of the views' solid background."""
    import cv2

    mask = (np.abs(img.astype(int) - np.asarray(background)).max(axis=2) <= 4).astype(np.uint8)
    n, _labels, stats, _c = cv2.connectedComponentsWithStats(mask, connectivity=4)
    big = [stats[i] for i in range(1, n) if stats[i][cv2.CC_STAT_AREA] > 0.03 * mask.size]
    if not big:
        return None
    x, y, w, h, _a = min(big, key=lambda s: (s[cv2.CC_STAT_TOP], s[cv2.CC_STAT_LEFT]))
    return int(x), int(y), int(x + w), int(y + h)


def colour_pixels(img: np.ndarray, rgb, tol: int = 45) -> int:
    return int((np.abs(img.astype(int) - np.asarray(rgb)).max(axis=2) <= tol).sum())


def check_view(img: np.ndarray) -> dict:
    """What the screenshot shows of the twin: the view region, the actuator's extent in it, marker pixels."""
    from softtwin.view.blueprint import VIEW_BACKGROUND
    from softtwin.view.convert import PREDICTED_COLOR, TRUTH_COLOR

    region = twin_view_region(img, VIEW_BACKGROUND)
    if region is None:
        return {"region": None}
    x0, y0, x1, y1 = region
    view = img[y0:y1, x0:x1]
    twin = np.abs(view.astype(int) - np.asarray(VIEW_BACKGROUND)).max(axis=2) > 4
    ys, xs = np.nonzero(twin)
    out = {"region": region, "twin_pixels": int(twin.sum()),
           "predicted": colour_pixels(view, PREDICTED_COLOR), "truth": colour_pixels(view, TRUTH_COLOR)}
    if len(xs):
        out["twin_box"] = (int(xs.min()), int(ys.min()), int(xs.max()), int(ys.max()))
        out["view_size"] = (x1 - x0, y1 - y0)
    return out


def framed(r: dict) -> bool:
    if not r.get("region") or r.get("twin_pixels", 0) < 400 or "twin_box" not in r:
        return False
    bx0, by0, bx1, by1 = r["twin_box"]
    w, h = r["view_size"]
    inside = bx0 > 2 and by0 > 2 and bx1 < w - 3 and by1 < h - 3  # nothing runs off an edge
    return inside and (bx1 - bx0) > 0.25 * w and r["predicted"] >= 4 and r["truth"] >= 4


def _wait_port(port: int, proc: subprocess.Popen, deadline: float) -> None:
    while time.monotonic() < deadline:
        assert proc.poll() is None, "rerun --serve-web exited"
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.1)
    raise AssertionError(f"rerun --serve-web did not open port {port}")


def test_web_viewer_frames_the_twin_and_shows_the_markers(demo_recording, tmp_path):
    import cv2

    from softtwin.view.serve import end_process_group

    if not CHROMIUM.exists():
        pytest.skip(f"{CHROMIUM} is missing (apt-get install chromium)")
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is in the test extra")
    rrd = tmp_path / "demo.rrd"
    assert main(["view", str(demo_recording), "--save", str(rrd), "--no-progress"]) == 0
    grpc, web = free_port(), free_port()
    proc = subprocess.Popen([RERUN, "--serve-web", "--bind", "127.0.0.1", "--port", str(grpc),
                             "--web-viewer-port", str(web), str(rrd)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    shot = tmp_path / "viewer.png"
    result: dict = {}
    try:
        deadline = time.monotonic() + GIVE_UP_S
        _wait_port(web, proc, deadline)
        url = f"http://127.0.0.1:{web}/?url={urllib.parse.quote(f'rerun+http://127.0.0.1:{grpc}/proxy', safe='')}"
        with sync_api.sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=FLAGS, headless=True)
            try:
                page = browser.new_page(viewport={"width": 1400, "height": 860})
                page.goto(url)
                while time.monotonic() < deadline:  # poll until the data is drawn (or give up)
                    page.wait_for_timeout(5000)
                    try:  # a page still compiling the wasm bundle can miss a frame: try again later
                        page.screenshot(path=str(shot), timeout=90_000)
                    except sync_api.TimeoutError:
                        continue
                    result = check_view(cv2.imread(str(shot))[:, :, ::-1])
                    if framed(result):
                        break
            finally:
                browser.close()
    finally:
        end_process_group(proc)
    assert result.get("region"), f"no 3D view with the softtwin background in {shot}"
    assert framed(result), (result, str(shot))
