"""Shared by the headset tests: real armature poses in the wire format, headless Chromium, screenshots."""

from __future__ import annotations

import contextlib
from pathlib import Path

import cv2
import numpy as np
import pytest

from softtwin.gateway.coords import to_parent_relative, unity_local_poses
from softtwin.gateway.formats import armature_json
from softtwin.profiles import load_profile
from softtwin.shape import ArmatureSolver
from softtwin.skin.gltf import MM_TO_M, SOFTTWIN_TO_GLTF

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--use-gl=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist"]
BACKGROUND_BGR = (0x26, 0x21, 0x1D)  # the page's clear colour #1d2126
PROFILE = "bellows-finger"


class FingerPoses:
    """Bone poses of the bellows finger from the real shape core (forward kinematics of a curl)."""

    def __init__(self) -> None:
        self.profile = load_profile(PROFILE)
        self.core = ArmatureSolver(self.profile)
        self.names = tuple(self.profile.bone_names)
        self.parents = tuple(self.profile.parent_indices)

    def base_frame(self, curl_rad: float) -> tuple[np.ndarray, np.ndarray]:
        """Base-frame positions (mm) and quaternions of a curl: angles growing along the chain."""
        n = len(self.core.layout.free_names)
        free = curl_rad * np.arange(1, n + 1) / n
        return self.core.pose_from_free(free)

    def armature_payload(self, curl_rad: float, seq: int, robot: str = "f1") -> bytes:
        """The gateway's JSON for this pose (its own encoder and conversion)."""
        p, q = self.base_frame(curl_rad)
        up, uq = unity_local_poses(p, q, self.parents, relative_to_parent=False)
        return armature_json(seq, 1_718_000_000_250_000_000 + seq, f"{robot}/base", self.names, up, uq)

    def gltf_local(self, curl_rad: float) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """What the page's bones must hold: local poses in the glb's frame (softtwin.skin.gltf), m."""
        p, q = self.base_frame(curl_rad)
        lp, lq = to_parent_relative(p, q, self.parents)
        c = np.asarray(SOFTTWIN_TO_GLTF, dtype=np.float64)
        lp = MM_TO_M * lp @ c.T
        lq = np.concatenate((lq[:, :3] @ c.T, lq[:, 3:]), axis=1)
        return {name: (lp[i], lq[i]) for i, name in enumerate(self.names)}


def assert_bones_match(bones: dict, expected: dict, atol: float = 1e-5) -> None:
    assert set(bones) == set(expected), f"page bones {sorted(bones)} != rig bones {sorted(expected)}"
    for name, (p, q) in expected.items():
        got_p, got_q = np.asarray(bones[name]["p"]), np.asarray(bones[name]["q"])
        assert np.allclose(got_p, p, atol=atol), f"{name}: position {got_p} != {p}"
        same = np.allclose(got_q, q, atol=atol) or np.allclose(got_q, -q, atol=atol)
        assert same, f"{name}: rotation {got_q} != {q}"


def bones_differ(a: dict, b: dict, atol: float = 1e-4) -> bool:
    return any(not np.allclose(a[n]["q"], b[n]["q"], atol=atol) or not np.allclose(a[n]["p"], b[n]["p"], atol=atol)
               for n in a)


def decode_png(png: bytes) -> np.ndarray:
    img = cv2.imdecode(np.frombuffer(png, dtype=np.uint8), cv2.IMREAD_COLOR)
    assert img is not None, "the screenshot is not a PNG"
    return img


def mesh_mask(img: np.ndarray, tol: int = 30) -> np.ndarray:
    """Pixels that are not the page background (the status line is masked out: top 40 px)."""
    mask = (np.abs(img.astype(np.int16) - np.array(BACKGROUND_BGR, dtype=np.int16)) > tol).any(axis=2)
    mask[:40] = False
    return mask


def mesh_region_change(a: np.ndarray, b: np.ndarray, tol: int = 30) -> tuple[float, int, int]:
    """(fraction of the mesh region that changed, mesh pixels in a, in b); the region is the
    bounding box of the mesh in either shot."""
    ma, mb = mesh_mask(a, tol), mesh_mask(b, tol)
    union = ma | mb
    if not union.any():
        return 0.0, 0, 0
    ys, xs = np.nonzero(union)
    box = (slice(ys.min(), ys.max() + 1), slice(xs.min(), xs.max() + 1))
    changed = (np.abs(a[box].astype(np.int16) - b[box].astype(np.int16)) > tol).any(axis=2)
    return float(changed.mean()), int(ma.sum()), int(mb.sum())


@contextlib.contextmanager
def chromium_page(width: int = 800, height: int = 600):
    """A headless Debian Chromium page (Playwright with the system browser; never a download)."""
    if not CHROMIUM.exists():
        pytest.skip(f"{CHROMIUM} is missing (apt-get install chromium): the WebXR page cannot be tested")
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is in the test extra")
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_FLAGS, headless=True)
        try:
            page = browser.new_page(viewport={"width": width, "height": height})
            page.errors = []
            page.on("pageerror", lambda exc: page.errors.append(str(exc)))
            yield page
        finally:
            browser.close()
