"""`softtwin bench radius`: radius extraction frames/s on 1280x720 frames on one core.

Frames are virtual flex-finger frames over the working range (radius 33-250 mm of a 100 mm finger,
and straight), JPEG-encoded and decoded once, as the stage sees them. The process is pinned to one
CPU (`sched_setaffinity`, restored afterwards) and OpenCV to one thread, so the figure is one
core's; every figure is CPU time of the benchmark's thread (other processes on a shared core do not
count; the wall-clock rate is given beside it), over `rounds` rounds (median and range).
Reported per variant: frames/s and ms per frame of the extraction from a decoded frame, the mean ms
of every step, the bare-library floor (the OpenCV, scikit-image and scipy calls the extraction made
on the same frames, replayed alone: `softtwin_bench.libcalls`) and the ratio ours / bare, the whole
stage step (`CurvatureCore.step`: JPEG decode to grey + extraction + message) per frame, and the
worst radius error against the rendered truth; beside the original C++ implementation's 11-18
frames/s.
Variants: the default (undistort the skeleton points, erosion sized to the finger) and the
original's order (undistort the frame, square 31x31 erosion).
"""

from __future__ import annotations

import statistics
import time

import cv2
import numpy as np

from softtwin.curvature.render import FlexCamera
from softtwin.msgs import header
from softtwin.sim.camera import encode_jpeg
from softtwin_bench.libcalls import record_calls, replay_ms
from softtwin_bench.onecore import cpu_ms_per_item, load_average, pin_one_core, ratio, restore_affinity, summary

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


def _bare_ms(extractor, images, seconds: float) -> float:
    # lazy: pulls in scipy, skimage
    import softtwin.camera.model as camera_model
    import softtwin.curvature.extract as extract
    import softtwin.curvature.fit as fit

    calls = record_calls(extractor.extract, images, modules=[(extract, "cv2"), (camera_model, "cv2")],
                         functions=[(extract, "skeletonize"), (fit, "leastsq")])
    return replay_ms(calls, seconds)


def _run_variant(extractor, core, jpegs, images, seconds: float, rounds: int) -> dict:
    # lazy: pulls in scipy, skimage
    from softtwin.curvature.extract import STEPS

    for img in images:
        extractor.extract(img)                     # warm-up
    timings: dict = {}
    ours, walls, bare, steps, frames = [], [], [], [], 0
    msgs = [{"header": header(k, "camera"), "format": "jpeg", "data": j} for k, j in enumerate(jpegs)]
    for _ in range(rounds):
        ms, wall_ms, n = cpu_ms_per_item(lambda img: extractor.extract(img, timings), images, seconds)
        ours.append(ms)
        walls.append(wall_ms)
        frames += n
        bare.append(_bare_ms(extractor, images, seconds))
        steps.append(cpu_ms_per_item(core.step, msgs, seconds)[0])
    c_dec = time.thread_time()
    for _ in range(3):
        for j in jpegs:
            cv2.imdecode(np.frombuffer(j, np.uint8), cv2.IMREAD_GRAYSCALE)
    decode_ms = 1e3 * (time.thread_time() - c_dec) / (3 * len(jpegs))
    errors = []
    for r_true, img in zip(RADII_MM, images):
        r = extractor.extract(img)
        if r_true:
            errors.append(abs(r.radius_mm - r_true) / r_true * 100 if r.status == 0 else float("inf"))
        else:
            errors.append(0.0 if r.status == 2 else float("inf"))
    out = summary(ours)
    b, st = summary(bare), summary(steps)
    out.update({"frames": frames, "wall_fps": round(1e3 / statistics.median(walls), 1),
                "steps_ms": {s: round(1e3 * timings[s] / frames, 3) for s in STEPS if s in timings},
                "bare_fps": b["fps"], "bare_ms_per_frame": b["ms_per_frame"], "bare_rounds_fps": b["rounds_fps"],
                "ratio_to_bare": ratio(ours, bare),
                "jpeg_decode_ms": round(decode_ms, 3),
                "stage_step_fps": st["fps"], "stage_step_ms": st["ms_per_frame"],
                "stage_step_rounds_fps": st["rounds_fps"],
                "max_error_percent": round(max(errors), 3), "meets_target": out["fps"] >= TARGET_FPS})
    return out


def run_radius_bench(seconds: float = 2.0, rounds: int = 3) -> dict:
    # lazy: pulls in scipy, skimage
    from softtwin.curvature.extract import ExtractConfig, RadiusExtractor
    from softtwin.curvature.stage import CurvatureCore

    if not seconds > 0:
        raise ValueError("seconds must be positive")
    if rounds < 1:
        raise ValueError("rounds must be at least 1")
    cam, jpegs, images = _frames()
    threads = cv2.getNumThreads()
    affinity = pin_one_core()
    cv2.setNumThreads(1)
    try:
        out: dict = {"size": f"{cam.image_size[0]}x{cam.image_size[1]}", "target_fps": TARGET_FPS,
                     "original_cpp_fps": list(ORIGINAL_CPP_FPS), "cores": 1 if affinity is not None else None,
                     "opencv_threads": 1, "radii_mm": list(RADII_MM), "rounds": rounds,
                     "load_average": load_average()}
        variants = {"default": ExtractConfig(),
                    "original order": ExtractConfig.scaled_original(cam.image_size[0], undistort="image")}
        for name, cfg in variants.items():
            out[name] = _run_variant(RadiusExtractor(cam.camera_model, cfg),
                                     CurvatureCore(cfg, cam.camera_model), jpegs, images, seconds, rounds)
        out["load_average_end"] = load_average()
        return out
    finally:
        cv2.setNumThreads(threads)
        restore_affinity(affinity)


def _rounds(fps: list[float]) -> str:
    return f"{min(fps):.0f}-{max(fps):.0f}" if len(fps) > 1 else f"{fps[0]:.0f}"


def format_radius_bench(results: dict) -> str:
    lo, hi = results["original_cpp_fps"]
    lines = [f"radius extraction on {results['size']} frames, one core ({len(results['radii_mm'])} frames: "
             f"radius 33-250 mm and straight), CPU time, median of {results['rounds']} rounds; load average "
             f"{results['load_average']} at start, {results['load_average_end']} at end; target "
             f"{results['target_fps']:.0f} frames/s"]
    for name in ("default", "original order"):
        r = results[name]
        steps = ", ".join(f"{k} {v:.2f}" for k, v in r["steps_ms"].items())
        lines.append(f"  {name}: {r['fps']:.0f} frames/s (rounds {_rounds(r['rounds_fps'])}; "
                     f"{r['ms_per_frame']:.2f} ms, "
                     f"{'meets' if r['meets_target'] else 'misses'} target; wall clock {r['wall_fps']:.0f}); "
                     f"bare OpenCV/scikit-image/scipy calls {r['bare_fps']:.0f} frames/s "
                     f"({r['bare_ms_per_frame']:.2f} ms), ours/bare {r['ratio_to_bare']:.2f}x; "
                     f"original C++ {lo:.0f}-{hi:.0f}")
        lines.append(f"    steps ms: {steps}")
        lines.append(f"    + JPEG decode to grey {r['jpeg_decode_ms']:.2f} ms: "
                     f"stage step {r['stage_step_fps']:.0f} frames/s "
                     f"({r['stage_step_ms']:.2f} ms); worst radius error {r['max_error_percent']:.2f} %")
    return "\n".join(lines)
