"""`softtwin bench footage`: marker extraction frames/s at 640x480 and 1280x720 on one core.

Frames are virtual-camera renders of the bellows finger (resized for 1280x720). The process is
pinned to one CPU and OpenCV to one thread; every rate is CPU time of the benchmark's thread over
`rounds` rounds (median and range), so other processes on a shared core do not count. Beside
`extract_markers`: the bare-library floor (the OpenCV calls it made on the same frames, replayed
alone: `softtwin_bench.libcalls`), the ratio ours / bare, and the original C++ implementation's
11-18 frames/s; then the footage stage in mm (`run_mm_bench`).
"""

from __future__ import annotations

import statistics
import time

import cv2
import numpy as np

import softtwin.footage.markers as markers_module
from softtwin.camera.model import CameraModel
from softtwin.footage.markers import extract_markers
from softtwin.footage.stage import FootageCore, MmConfig
from softtwin.msgs import header
from softtwin.profiles.profile import load_profile
from softtwin.sim.actuator import VirtualActuator
from softtwin.sim.camera import CameraRenderer, encode_jpeg
from softtwin_bench.libcalls import record_calls, replay_ms
from softtwin_bench.onecore import cpu_ms_per_item, load_average, pin_one_core, ratio, restore_affinity, summary

TARGETS_FPS = {"640x480": 200.0, "1280x720": 60.0}
ORIGINAL_CPP_FPS = (11.0, 18.0)


def _frames(n: int = 8) -> list[np.ndarray]:
    actuator = VirtualActuator(load_profile("bellows-finger"), seed=0)
    cam = CameraRenderer(seed=0)
    frames = []
    for k in range(n * 20):
        s = actuator.step_auto(0.01)
        if k % 20 == 0:
            frames.append(cam.render_sample(s).image)
    return frames


def run_footage_bench(seconds: float = 1.0, rounds: int = 3) -> dict:
    """Frames per second of `extract_markers` at 640x480 and 1280x720 and of its OpenCV calls alone,
    on one core with `cv2.setNumThreads(1)` (both restored afterwards)."""
    if not seconds > 0 or rounds < 1:
        raise ValueError("seconds must be positive and rounds at least 1")
    threads = cv2.getNumThreads()
    affinity = pin_one_core()
    cv2.setNumThreads(1)
    try:
        base = _frames()
        out: dict = {"threads": 1, "cores": 1 if affinity is not None else None, "rounds": rounds,
                     "original_cpp_fps": list(ORIGINAL_CPP_FPS), "load_average": load_average()}
        for w, h in ((640, 480), (1280, 720)):
            frames = [f if f.shape[:2] == (h, w) else cv2.resize(f, (w, h), interpolation=cv2.INTER_LINEAR)
                      for f in base]
            markers = [len(extract_markers(f)) for f in frames]     # warm-up, and the count
            calls = record_calls(extract_markers, frames, modules=[(markers_module, "cv2")])
            ours, bare, wall, n = [], [], [], 0
            for _ in range(rounds):
                ms, wall_ms, k = cpu_ms_per_item(extract_markers, frames, seconds)
                ours.append(ms)
                wall.append(wall_ms)
                n += k
                bare.append(replay_ms(calls, seconds))
            key = f"{w}x{h}"
            r, b = summary(ours), summary(bare)
            r.update({"frames": n, "wall_fps": round(1e3 / statistics.median(wall), 1),
                      "markers_per_frame": round(float(np.mean(markers)), 2),
                      "bare_fps": b["fps"], "bare_ms_per_frame": b["ms_per_frame"], "bare_rounds_fps": b["rounds_fps"],
                      "ratio_to_bare": ratio(ours, bare),
                      "target_fps": TARGETS_FPS[key], "meets_target": r["fps"] >= TARGETS_FPS[key]})
            out[key] = r
        out["mm"] = run_mm_bench(seconds, n_frames=max(30, int(300 * min(1.0, seconds))))
        out["load_average_end"] = load_average()
        return out
    finally:
        cv2.setNumThreads(threads)
        restore_affinity(affinity)


def format_footage_bench(results: dict) -> str:
    lo, hi = results["original_cpp_fps"]
    lines = [f"footage markers, one core, CPU time, median of {results['rounds']} rounds; load average "
             f"{results['load_average']} at start, {results['load_average_end']} at end"]
    for size in ("640x480", "1280x720"):
        r = results[size]
        rng = r["rounds_fps"]
        lines.append(f"  {size}: {r['fps']:.0f} frames/s (rounds {min(rng):.0f}-{max(rng):.0f}; "
                     f"{r['ms_per_frame']:.2f} ms, target {r['target_fps']:.0f}: "
                     f"{'met' if r['meets_target'] else 'missed'}; wall clock {r['wall_fps']:.0f}); "
                     f"bare OpenCV calls {r['bare_fps']:.0f} frames/s ({r['bare_ms_per_frame']:.2f} ms), "
                     f"ours/bare {r['ratio_to_bare']:.2f}x; original C++ {lo:.0f}-{hi:.0f}")
    mm = results["mm"]
    lines.append(f"footage markers in mm (640x480): conversion {mm['conversion_fps']:.0f} frames/s "
                 f"({mm['conversion_us']:.0f} us); whole step {mm['step_with_mm_fps']:.0f} frames/s with mm, "
                 f"{mm['step_pixels_only_fps']:.0f} without; error vs virtual truth over {mm['frames_in_mm']} "
                 f"frames: mean {mm['mean_error_mm']:.4f} mm, p95 {mm['p95_error_mm']:.4f}, "
                 f"max {mm['max_error_mm']:.4f}")
    return "\n".join(lines)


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
    print(format_footage_bench(run_footage_bench()))
