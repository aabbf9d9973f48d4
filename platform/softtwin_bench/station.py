"""`softtwin bench session`: whether the full session loop holds 10 Hz with host-stamp jitter p99 < 2 ms.

Runs the real thing: ``StationSession`` against the emulated station on a pty (its own process),
recording to a temporary MCAP through the recorder, once without a camera and once with the
virtual camera and the radius stage (worker process). Jitter is the deviation of each interval
between consecutive request stamps from the period. The load average is reported beside the
figures: on a shared 2-core machine the scheduler's wake-up latency dominates them.

Before each case the bare reference runs as long (:func:`bare_serial_loop`): pyserial alone against
the same emulated station in its own process, the same request on the same sleep-until grid, so the
ratio ours/bare says what the session's work (Zenoh, recorder, camera) adds to the host's own jitter.
"""

from __future__ import annotations

import math
import os
import tempfile
import time
from pathlib import Path

import serial

from softtwin.bus.ports import free_port
from softtwin.bus.session import BusConfig, open_session
from softtwin.msgs import SchemaRegistry
from softtwin.profiles import load_profile
from softtwin.station import protocol as proto
from softtwin.station.emulated import EmulatorProcess
from softtwin.station.firmware import FirmwareConfig
from softtwin.station.session import SessionConfig, StationSession, jitter_stats, plant_config_for, sleep_until
from softtwin_bench.procs import ratio_or_none

TARGET_P99_MS = 2.0


def bare_serial_loop(profile, seconds: float, rate_hz: float, timeout_s: float = 0.05,
                     realtime_priority: int | None = None) -> dict:
    """The floor of the session loop: a plain pyserial loop against the emulated station (its own process,
    as in the session), ``$SMP`` on the same monotonic grid with the same ``sleep_until`` and the same
    skip of overrun ticks, the host stamp just before the write, the answer line read; nothing parsed,
    published or recorded. With ``realtime_priority`` this thread and the board run SCHED_FIFO."""
    period_s = 1.0 / rate_hz
    n_ticks = int(math.floor(seconds * rate_hz + 1e-9))
    request = proto.encode_sample_request()
    stamps: list[int] = []
    answers = timeouts = skipped = 0
    load_before = os.getloadavg()[0]
    previous = None
    with EmulatorProcess(FirmwareConfig(plant=plant_config_for(profile)), realtime_priority=realtime_priority) as emu:
        with serial.serial_for_url(emu.path, baudrate=profile.serial.baud, timeout=timeout_s) as ser:
            if realtime_priority is not None:
                try:
                    previous = (os.sched_getscheduler(0), os.sched_getparam(0))
                    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(realtime_priority))
                except (OSError, AttributeError):
                    previous = None
            try:
                t0 = time.monotonic() + period_s
                k = 0
                while k < n_ticks:
                    sleep_until(t0 + k * period_s)
                    stamps.append(time.time_ns())
                    ser.write(request)
                    if ser.readline().endswith(b"\n"):
                        answers += 1
                    else:
                        timeouts += 1
                    k += 1
                    behind = min(int((time.monotonic() - t0) / period_s) - k, n_ticks - k)
                    if behind > 0:
                        k += behind
                        skipped += behind
            finally:
                if previous is not None:
                    os.sched_setscheduler(0, *previous)
    span_s = (stamps[-1] - stamps[0]) / 1e9 if len(stamps) > 1 else 0.0
    t = jitter_stats(stamps, period_s)
    return {"requests": len(stamps), "answers": answers, "timeouts": timeouts, "skipped_ticks": skipped,
            "rate_hz": (len(stamps) - 1) / span_s if span_s else 0.0,
            "jitter_p50_ms": t.get("jitter_p50_ms"), "jitter_p99_ms": t.get("jitter_p99_ms"),
            "jitter_max_ms": t.get("jitter_max_ms"), "load_before": load_before, "load_after": os.getloadavg()[0],
            "realtime": "off" if realtime_priority is None else
            ("this thread SCHED_FIFO" if previous is not None else "not permitted; normal scheduling")}


def jitter_ratios(ours: dict, bare: dict) -> dict:
    """Our jitter p50/p99/max as multiples of the bare loop's (None where a side has no figure)."""
    return {k: ratio_or_none(ours.get(f"jitter_{k}_ms"), bare.get(f"jitter_{k}_ms")) for k in ("p50", "p99", "max")}


def run_session_bench(seconds: float = 20.0, rate_hz: float = 10.0, cases: tuple[str, ...] = ("none", "sim"),
                      realtime_priority: int | None = None, say=lambda m: None, bare: bool = True) -> dict:
    if not seconds > 0:
        raise ValueError("--seconds must be positive")
    profile = load_profile("flex-finger")
    registry = SchemaRegistry.default()
    out: dict = {"seconds": seconds, "rate_hz": rate_hz, "target_p99_ms": TARGET_P99_MS, "cpus": os.cpu_count()}
    with tempfile.TemporaryDirectory(prefix="softtwin-bench-session-") as tmp:
        for camera in cases:
            bare_result = None
            if bare:
                say(f"bench session: bare pyserial loop, {seconds:g} s at {rate_hz:g} Hz")
                bare_result = bare_serial_loop(profile, seconds, rate_hz, realtime_priority=realtime_priority)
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
            if bare_result is not None:
                out[camera]["bare"] = bare_result
                out[camera]["ratio_to_bare"] = jitter_ratios(out[camera], bare_result)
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
        b = c.get("bare")
        if b is not None:
            ratio = c["ratio_to_bare"]
            lines.append(
                f"    bare pyserial loop (same emulator, same grid, nothing recorded): {b['answers']}/{b['requests']} "
                f"answers at {b['rate_hz']:.2f} Hz, jitter p50 {_ms(b['jitter_p50_ms'])}, p99 "
                f"{_ms(b['jitter_p99_ms'])}, max {_ms(b['jitter_max_ms'])}; load average {b['load_before']:.1f} -> "
                f"{b['load_after']:.1f}")
            lines.append(f"    ours/bare jitter: p50 {_x(ratio['p50'])}, p99 {_x(ratio['p99'])}, "
                         f"max {_x(ratio['max'])}")
    return "\n".join(lines)


def _ms(v) -> str:
    return "n/a" if v is None else f"{v:.3f} ms"


def _x(v) -> str:
    return "n/a" if v is None else f"{v:.3g}x"
