"""Small video files for the capture tests, written with cv2.VideoWriter from virtual-camera renders."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from softtwin.profiles import load_profile
from softtwin.sim.actuator import VirtualActuator
from softtwin.sim.camera import CameraRenderer


def write_virtual_video(path: Path, n: int = 30, fps: float = 30.0, fourcc: str = "MJPG", seed: int = 7) -> np.ndarray:
    """Writes `n` frames of the virtual actuator moving; returns the true markers (n, markers, 2) in mm."""
    act = VirtualActuator(load_profile("bellows-finger"), seed=seed)
    cam = CameraRenderer(seed=seed)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, (cam.config.width, cam.config.height))
    assert writer.isOpened(), f"VideoWriter cannot write {fourcc} to {path}"
    truth = []
    for k in range(n):
        for _ in range(3):
            s = act.step_auto(1.0 / (3 * fps))
        writer.write(cam.render_sample(s).image)
        truth.append(np.asarray(s.markers_mm, dtype=np.float64))
    writer.release()
    return np.stack(truth)


def jpeg_offsets(data: bytes) -> list[int]:
    """Offsets of the JPEG start-of-image markers in an MJPG .avi (one per frame)."""
    out, i = [], data.find(b"\xff\xd8\xff")
    while i >= 0:
        out.append(i)
        i = data.find(b"\xff\xd8\xff", i + 3)
    return out


def corrupt_frames(src: Path, dst: Path, frames: list[int]) -> None:
    """A copy of an MJPG .avi with the headers of the given frames zeroed (undecodable JPEGs)."""
    data = bytearray(src.read_bytes())
    offsets = jpeg_offsets(bytes(data))
    for k in frames:
        s = offsets[k]
        data[s + 2:s + 300] = bytes(298)
    dst.write_bytes(bytes(data))
