"""Marker extraction throughput (single-threaded OpenCV) on virtual-camera frames."""

from __future__ import annotations

import time

import cv2
import numpy as np

from softtwin.camera.model import CameraModel
from softtwin.footage.markers import extract_markers
from softtwin.footage.stage import FootageCore, MmConfig
from softtwin.msgs import header
from softtwin.profiles.profile import load_profile
from softtwin.sim.actuator import VirtualActuator
from softtwin.sim.camera import CameraRenderer, encode_jpeg

TARGETS_FPS = {"640x480": 200.0, "1280x720": 60.0}


def _frames(n: int = 8) -> list[np.ndarray]:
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
        out["mm"] = run_mm_bench(seconds, n_frames=max(30, int(300 * min(1.0, seconds))))
        return out
    finally:
        cv2.setNumThreads(threads)


def run_mm_bench(seconds: float = 1.0, n_frames: int = 300) -> dict:
    """The footage stage in mm on virtual-camera JPEG frames (640x480): frames/s of the pixel -> mm
    conversion with id assignment alone and of the whole step with and without it, and the mean
    error of the markers in mm against the actuator's exact truth over `n_frames` frames."""
    profile = load_profile("bellows-finger")
    actuator = VirtualActuator(profile, seed=1)
    cam = CameraRenderer(seed=1)
    msgs, truth = [], []
    for k in range(n_frames * 3):
        s = actuator.step_auto(0.01, t_ns=k * 10_000_000)
        if k % 3 == 0:
            msgs.append({"header": header(s.t_ns, "camera"), "format": "jpeg",
                         "data": encode_jpeg(cam.render_sample(s).image, 90)})
            truth.append(np.asarray(s.markers_mm))
    core = FootageCore(camera_model=CameraModel.for_sim(), mm=MmConfig.from_profile(profile))
    errors, px = [], []
    for m, t in zip(msgs, truth):
        out = core.step(m)
        px.append(np.asarray(out["footage/markers"]["positions"]).reshape(-1, 2))
        if "footage/markers_mm" in out:
            pos = np.asarray(out["footage/markers_mm"]["positions"]).reshape(-1, 3)[:, :2]
            errors.append(np.linalg.norm(pos - t, axis=1))
    errors = np.concatenate(errors) if errors else np.full(1, np.nan)

    def rate(fn, items) -> float:
        n, t0 = 0, time.perf_counter()
        while True:
            fn(items[n % len(items)])
            n += 1
            el = time.perf_counter() - t0
            if el >= seconds and n >= 10:
                return n / el

    frames_in_mm = int(core.counters.out_mm)
    hdr = msgs[0]["header"]
    conv_fps = rate(lambda p: core._markers_mm((480, 640), p, hdr), px)
    step_mm_fps = rate(core.step, msgs)
    step_px_fps = rate(FootageCore().step, msgs)
    return {"conversion_fps": round(conv_fps, 1), "conversion_us": round(1e6 / conv_fps, 1),
            "step_with_mm_fps": round(step_mm_fps, 1), "step_pixels_only_fps": round(step_px_fps, 1),
            "frames": len(msgs), "frames_in_mm": frames_in_mm,
            "mean_error_mm": round(float(errors.mean()), 4), "p95_error_mm": round(float(np.percentile(errors, 95)), 4),
            "max_error_mm": round(float(errors.max()), 4)}


if __name__ == "__main__":
    import json
    print(json.dumps(run_footage_bench(), indent=2))
