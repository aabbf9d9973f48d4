"""`softtwin bench session`: whether the full session loop holds 10 Hz with host-stamp jitter p99 < 2 ms.

Runs the real thing: ``StationSession`` against the emulated station on a pty (its own process),
recording to a temporary MCAP through the recorder, once without a camera and once with the
virtual camera and the radius stage (worker process). Jitter is the deviation of each interval
between consecutive request stamps from the period. The load average is reported beside the
figures: on a shared 2-core machine the scheduler's wake-up latency dominates them.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from softtwin.bus.ports import free_port
from softtwin.bus.session import BusConfig, open_session
from softtwin.msgs import SchemaRegistry
from softtwin.profiles import load_profile
from softtwin.station.session import SessionConfig, StationSession

TARGET_P99_MS = 2.0


def run_session_bench(seconds: float = 20.0, rate_hz: float = 10.0, cases: tuple[str, ...] = ("none", "sim"),
                      realtime_priority: int | None = None, say=lambda m: None) -> dict:
    if not seconds > 0:
        raise ValueError("--seconds must be positive")
    profile = load_profile("flex-finger")
    registry = SchemaRegistry.default()
    out: dict = {"seconds": seconds, "rate_hz": rate_hz, "target_p99_ms": TARGET_P99_MS, "cpus": os.cpu_count()}
    with tempfile.TemporaryDirectory(prefix="softtwin-bench-session-") as tmp:
        for camera in cases:
            say(f"bench session: camera {camera}, {seconds:g} s at {rate_hz:g} Hz")
            load_before = os.getloadavg()[0]
            config = SessionConfig(duration_s=seconds, rate_hz=rate_hz, output=Path(tmp) / f"{camera}.mcap",
                                   camera=camera, realtime_priority=realtime_priority)
            session = open_session(BusConfig(multicast=False, listen=(f"tcp/127.0.0.1:{free_port()}",)))
            try:
                station = StationSession(session, profile, profile.robot_id, config, registry)
                try:
                    summary = station.run()
                finally:
                    result = station.close()
            finally:
                session.close()
            t = summary["timing"]
            c = summary["client"]
            out[camera] = {
                "requests": summary["requests"], "samples": summary["samples"],
                "rate_hz": (summary["requests"] - 1) / summary["duration_s"] if summary["duration_s"] else 0.0,
                "jitter_p50_ms": t.get("jitter_p50_ms"), "jitter_p99_ms": t.get("jitter_p99_ms"),
                "jitter_max_ms": t.get("jitter_max_ms"), "errors": c["errors"], "lost_answers": c["lost_answers"],
                "camera": summary.get("camera"), "radius": summary.get("radius"),
                "recorded": int(result.get("stats", {}).get("written_total", 0)),
                "recording_dropped": int(result.get("stats", {}).get("dropped_total", 0)),
                "recording_drop_detail": {k: v for k, v in result.get("stats", {}).items()
                                          if k.startswith(("dropped.", "type_change."))},
                "client_last_error": c["last_error"],
                "load_before": load_before, "load_after": os.getloadavg()[0],
                "meets_target": (t.get("jitter_p99_ms") or 1e9) < TARGET_P99_MS, "realtime": summary["realtime"],
            }
    return out


def format_session_bench(r: dict) -> str:
    lines = [f"softtwin bench session: {r['seconds']:g} s at {r['rate_hz']:g} Hz per case, emulated station on a "
             f"pty, recorded; target host-stamp jitter p99 < {r['target_p99_ms']:g} ms ({r['cpus']} CPUs)"]
    for camera in ("none", "sim"):
        if camera not in r:
            continue
        c = r[camera]
        cam = c["camera"] or {}
        lines.append(
            f"  camera {camera:<4}: {c['samples']}/{c['requests']} samples at {c['rate_hz']:.2f} Hz, jitter p50 "
            f"{c['jitter_p50_ms']:.3f} ms, p99 {c['jitter_p99_ms']:.3f} ms, max {c['jitter_max_ms']:.3f} ms "
            f"({'meets' if c['meets_target'] else 'misses'} the target); errors {c['errors'] or 'none'}; "
            + (f"frames {cam.get('frames', 0)} ({cam.get('dropped', 0)} dropped); " if cam else "")
            + f"recorded {c['recorded']} messages, {c['recording_dropped']} dropped; load average "
              f"{c['load_before']:.1f} -> {c['load_after']:.1f}; scheduling {c['realtime']}")
    return "\n".join(lines)
