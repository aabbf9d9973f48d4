"""Marker extraction throughput (single-threaded OpenCV) on virtual-camera frames."""

from __future__ import annotations

import time

import cv2
import numpy as np

TARGETS_FPS = {"640x480": 200.0, "1280x720": 60.0}


def _frames(n: int = 8) -> list[np.ndarray]:
    from softtwin.profiles.profile import load_profile
    from softtwin.sim.actuator import VirtualActuator
    from softtwin.sim.camera import CameraRenderer

    actuator = VirtualActuator(load_profile("bellows-finger"), seed=0)
    cam = CameraRenderer(seed=0)
    frames = []
    for k in range(n * 20):
        s = actuator.step_auto(0.01)
        if k % 20 == 0:
            frames.append(cam.render_sample(s).image)
    return frames


def run_footage_bench(seconds: float = 1.0) -> dict:
    """Frames per second of `extract_markers` at 640x480 and 1280x720, with `cv2.setNumThreads(1)`
    (restored afterwards). Frames are virtual-camera renders (resized for 1280x720)."""
    from softtwin.footage.markers import extract_markers

    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        base = _frames()
        out: dict = {}
        for w, h in ((640, 480), (1280, 720)):
            frames = [f if f.shape[:2] == (h, w) else cv2.resize(f, (w, h), interpolation=cv2.INTER_LINEAR)
                      for f in base]
            for f in frames[:2]:
                extract_markers(f)           # warm-up
            n = 0
            markers = 0
            t0 = time.perf_counter()
            while True:
                markers += len(extract_markers(frames[n % len(frames)]))
                n += 1
                el = time.perf_counter() - t0
                if el >= seconds and n >= 10:
                    break
            key = f"{w}x{h}"
            fps = n / el
            out[key] = {"fps": round(fps, 1), "ms_per_frame": round(1e3 * el / n, 3), "frames": n,
                        "markers_per_frame": round(markers / n, 2), "target_fps": TARGETS_FPS[key],
                        "meets_target": fps >= TARGETS_FPS[key]}
        out["threads"] = 1
        return out
    finally:
        cv2.setNumThreads(threads)


if __name__ == "__main__":
    import json
    print(json.dumps(run_footage_bench(), indent=2))
