"""One-core CPU timing for the frame benchmarks (radius, footage).

The machines these run on are shared: wall-clock rates move with other people's load, so the
frame benchmarks pin themselves to one CPU and count the CPU time of their own thread, in a few
rounds (median and range), with the load average at start and end beside them.
"""

from __future__ import annotations

import os
import statistics
import time


def pin_one_core():
    """Pin to one CPU (the first allowed); returns the previous affinity for `restore_affinity`, or None."""
    if not hasattr(os, "sched_getaffinity"):
        return None
    before = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {min(before)})
    return before


def restore_affinity(before) -> None:
    if before is not None:
        os.sched_setaffinity(0, before)


def load_average() -> float | None:
    return round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None


def cpu_ms_per_item(fn, items: list, seconds: float) -> tuple[float, float, int]:
    """(CPU ms of this thread per item, wall ms per item, items) of `fn` over `items` round robin for
    at least `seconds` of wall time and two passes."""
    n = 0
    t0, c0 = time.perf_counter(), time.thread_time()
    while True:
        fn(items[n % len(items)])
        n += 1
        wall = time.perf_counter() - t0
        if wall >= seconds and n >= 2 * len(items):
            return 1e3 * (time.thread_time() - c0) / n, 1e3 * wall / n, n


def summary(ms: list[float]) -> dict:
    """Median and range of per-round ms per frame, as frames/s too."""
    med = statistics.median(ms)
    return {"ms_per_frame": round(med, 3), "fps": round(1e3 / med, 1),
            "rounds_fps": [round(1e3 / m, 1) for m in ms]}


def ratio(ours_ms: list[float], bare_ms: list[float]) -> float:
    """Median over rounds of ours / bare (each round's pair measured back to back)."""
    return round(statistics.median(o / b for o, b in zip(ours_ms, bare_ms)), 2)
