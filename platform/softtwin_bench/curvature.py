"""`softtwin bench radius`: radius extraction frames/s on 1280x720 frames on one core.

Frames are virtual flex-finger frames over the working range (radius 33-250 mm of a 100 mm finger,
and straight), JPEG-encoded and decoded once, as the stage sees them. The process is pinned to one
CPU (`sched_setaffinity`, restored afterwards) and OpenCV to one thread, so the figure is one
core's. Reported per variant: frames/s and ms per frame of the extraction from a decoded frame,
the mean ms of every step (all CPU time of the benchmark's thread, so other processes on a shared
core do not count; the wall-clock rate is given beside it), and the whole stage step
(`CurvatureCore.step`: JPEG decode to grey + extraction + message) per frame; the worst radius error
against the rendered truth.
Variants: the default (undistort the skeleton points, erosion sized to the finger) and the
original's order (undistort the frame, square 31x31 erosion).
"""

from __future__ import annotations

import os
import time

import cv2
import numpy as np

from softtwin.curvature.render import FlexCamera
from softtwin.msgs import header
from softtwin.sim.camera import encode_jpeg

TARGET_FPS = 100.0
ORIGINAL_CPP_FPS = (11.0, 18.0)
RADII_MM = (33.0, 45.0, 60.0, 80.0, 110.0, 150.0, 200.0, 250.0, 0.0)
LENGTH_MM = 100.0


def _frames(seed: int = 0):
    # lazy: pulls in scipy, skimage
    from softtwin.curvature.extract import decode_jpeg

    cam = FlexCamera(seed=seed)
    jpegs = [encode_jpeg(cam.render(1.0 / r if r else 0.0, LENGTH_MM), 90) for r in RADII_MM]
    return cam, jpegs, [decode_jpeg(j) for j in jpegs]


def _pin_one_core():
    """Pin to one CPU (the first allowed); returns the previous affinity to restore, or None."""
    if not hasattr(os, "sched_getaffinity"):
        return None
    before = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {min(before)})
    return before


def _run_variant(extractor, core, jpegs, images, seconds: float) -> dict:
    # lazy: pulls in scipy, skimage
    from softtwin.curvature.extract import STEPS

    for img in images:
        extractor.extract(img)                     # warm-up
    timings: dict = {}
    n = 0
    t0, c0 = time.perf_counter(), time.thread_time()
    while True:
        extractor.extract(images[n % len(images)], timings)
        n += 1
        wall = time.perf_counter() - t0
        if wall >= seconds and n >= 2 * len(images):
            break
    el = time.thread_time() - c0
    c_dec = time.thread_time()
    for _ in range(3):
        for j in jpegs:
            cv2.imdecode(np.frombuffer(j, np.uint8), cv2.IMREAD_GRAYSCALE)
    decode_ms = 1e3 * (time.thread_time() - c_dec) / (3 * len(jpegs))
    msgs = [{"header": header(k, "camera"), "format": "jpeg", "data": j} for k, j in enumerate(jpegs)]
    m = 0
    t1, c1 = time.perf_counter(), time.thread_time()
    while True:
        core.step(msgs[m % len(msgs)])
        m += 1
        if time.perf_counter() - t1 >= seconds and m >= 2 * len(msgs):
            break
    el_step = time.thread_time() - c1
    errors = []
    for r_true, img in zip(RADII_MM, images):
        r = extractor.extract(img)
        if r_true:
            errors.append(abs(r.radius_mm - r_true) / r_true * 100 if r.status == 0 else float("inf"))
        else:
            errors.append(0.0 if r.status == 2 else float("inf"))
    fps = n / el
    return {"fps": round(fps, 1), "ms_per_frame": round(1e3 * el / n, 3), "frames": n,
            "wall_fps": round(n / wall, 1),
            "steps_ms": {s: round(1e3 * timings[s] / n, 3) for s in STEPS if s in timings},
            "jpeg_decode_ms": round(decode_ms, 3),
            "stage_step_fps": round(m / el_step, 1), "stage_step_ms": round(1e3 * el_step / m, 3),
            "max_error_percent": round(max(errors), 3), "meets_target": fps >= TARGET_FPS}


def run_radius_bench(seconds: float = 2.0) -> dict:
    # lazy: pulls in scipy, skimage
    from softtwin.curvature.extract import ExtractConfig, RadiusExtractor
    from softtwin.curvature.stage import CurvatureCore

    if not seconds > 0:
        raise ValueError("seconds must be positive")
    cam, jpegs, images = _frames()
    threads = cv2.getNumThreads()
    affinity = _pin_one_core()
    cv2.setNumThreads(1)
    try:
        out: dict = {"size": f"{cam.image_size[0]}x{cam.image_size[1]}", "target_fps": TARGET_FPS,
                     "original_cpp_fps": list(ORIGINAL_CPP_FPS), "cores": 1 if affinity is not None else None,
                     "opencv_threads": 1, "radii_mm": list(RADII_MM),
                     "load_average": round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None}
        variants = {"default": ExtractConfig(),
                    "original order": ExtractConfig.scaled_original(cam.image_size[0], undistort="image")}
        for name, cfg in variants.items():
            out[name] = _run_variant(RadiusExtractor(cam.camera_model, cfg),
                                     CurvatureCore(cfg, cam.camera_model), jpegs, images, seconds)
        return out
    finally:
        cv2.setNumThreads(threads)
        if affinity is not None:
            os.sched_setaffinity(0, affinity)


def format_radius_bench(results: dict) -> str:
    lo, hi = results["original_cpp_fps"]
    lines = [f"radius extraction on {results['size']} frames, one core ({len(results['radii_mm'])} frames: "
             f"radius 33-250 mm and straight); target {results['target_fps']:.0f} frames/s, "
             f"original C++ {lo:.0f}-{hi:.0f}"]
    for name in ("default", "original order"):
        r = results[name]
        steps = ", ".join(f"{k} {v:.2f}" for k, v in r["steps_ms"].items())
        lines.append(f"  {name}: {r['fps']:.0f} frames/s ({r['ms_per_frame']:.2f} ms/frame CPU, "
                     f"{'meets' if r['meets_target'] else 'misses'} target; wall clock {r['wall_fps']:.0f} frames/s "
                     f"at load {results['load_average']}); steps ms: {steps}")
        lines.append(f"    + JPEG decode to grey {r['jpeg_decode_ms']:.2f} ms: "
                     f"stage step {r['stage_step_fps']:.0f} frames/s "
                     f"({r['stage_step_ms']:.2f} ms); worst radius error {r['max_error_percent']:.2f} %")
    return "\n".join(lines)
