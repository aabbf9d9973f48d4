"""The soak benchmark's verdicts, apart from the processes: memory growth, sequence gaps, split files,
and its report (`format_soak`).

Pure functions over samples and files, so `softtwin bench soak` and its test judge the same way.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from softtwin.replay.timeline import Timeline
from softtwin_bench.procs import LATENCY_BIN_NS, LATENCY_BINS

TARGETS = {"rss_growth_pct": 5.0, "drops": 0}


def rss_growth(t_s: list[float], rss_kib: list[int], warmup_s: float, window_s: float) -> dict:
    """Growth of one process: median of the last `window_s` vs median of the first `window_s` after warm-up.

    Medians, not single samples, so that one allocator hiccup does not decide the verdict."""
    t = np.asarray(t_s, dtype=np.float64)
    v = np.asarray(rss_kib, dtype=np.float64)
    if t.size == 0:
        return {"samples": 0, "first_mib": float("nan"), "last_mib": float("nan"), "max_mib": float("nan"),
                "growth_pct": float("nan")}
    first = v[(t >= warmup_s) & (t < warmup_s + window_s)]
    last = v[t >= t[-1] - window_s]
    if first.size == 0:
        first = v[:1]
    a, b = float(np.median(first)), float(np.median(last))
    return {"samples": int(t.size), "first_mib": a / 1024, "last_mib": b / 1024, "max_mib": float(v.max()) / 1024,
            "growth_pct": 100.0 * (b - a) / a if a > 0 else float("nan")}


def rss_max_by_period(t_s: list[float], rss_kib: list[int], period_s: float) -> list[float]:
    """The largest RSS (MiB) in each `period_s` of the run (a split period): a leak keeps rising from one
    to the next, a structure bounded per file levels off."""
    out: dict[int, float] = {}
    for t, v in zip(t_s, rss_kib):
        k = int(t // period_s)
        out[k] = max(out.get(k, 0.0), v / 1024)
    return [round(out[k], 1) for k in sorted(out)]


class SequenceTally:
    """Per key: count, first/last sequence and interior gaps (missing numbers between two received ones).

    Numbers missing before a key's first recorded sample are start-up (the recorder's link not up yet),
    reported apart; a gap between two recorded samples is a drop."""

    def __init__(self) -> None:
        self.count: dict[str, int] = {}
        self.first: dict[str, int] = {}
        self.last: dict[str, int] = {}
        self.gaps: dict[str, int] = {}
        self.reorders: dict[str, int] = {}

    def add(self, key: str, sequence: int) -> None:
        n = self.count.get(key, 0)
        self.count[key] = n + 1
        if sequence <= 0:  # not a sequenced stream (latched or unsequenced)
            return
        prev = self.last.get(key)
        if prev is None:
            self.first[key] = sequence
        elif sequence > prev + 1:
            self.gaps[key] = self.gaps.get(key, 0) + sequence - prev - 1
        elif sequence <= prev:
            self.reorders[key] = self.reorders.get(key, 0) + 1
            return
        self.last[key] = sequence

    def summary(self) -> dict:
        return {"keys": len(self.count), "messages": sum(self.count.values()), "gaps": sum(self.gaps.values()),
                "reordered": sum(self.reorders.values()), "gaps_by_key": dict(self.gaps),
                "head_missed": sum(max(0, f - 1) for f in self.first.values())}


def read_split_file(path: Path) -> dict:
    """Every message of one file through the reference `mcap` reader, against its summary's statistics.

    A file that cannot be read gives `readable: False` and the reader's complaint, never an exception."""
    n, stated, error = 0, None, None
    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            stated = summary.statistics.message_count if summary is not None and summary.statistics else None
            if stated is None:
                error = "no summary (not finalized)"
            for _schema, _channel, _message in reader.iter_messages(log_time_order=False):
                n += 1
    except Exception as exc:  # the reference reader's own errors (bad magic, truncated records, ...)
        error = f"{type(exc).__name__}: {exc}"[:300]
    size_mb = path.stat().st_size / 1e6 if path.exists() else 0.0
    return {"path": str(path), "size_mb": size_mb, "messages_read": n, "messages_stated": stated,
            "readable": error is None and n == stated, "error": error}


def softtwin_info(path: Path, timeout_s: float = 600.0) -> dict:
    """`softtwin info --json` of a file or manifest, as a user runs it; {"error": ...} when it fails."""
    try:
        p = subprocess.run([sys.executable, "-m", "softtwin", "info", "--json", str(path)], capture_output=True,
                           text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return {"error": f"softtwin info {path} did not finish in {timeout_s:.0f} s"}
    if p.returncode != 0:
        return {"error": f"softtwin info {path} exited with {p.returncode}: {p.stderr.strip()[-300:]}"}
    try:
        return json.loads(p.stdout)
    except ValueError:
        return {"error": f"softtwin info {path} printed no JSON"}


def replay_as_one(manifest: Path) -> dict:
    """The session through `Timeline` over its manifest: every sample once, log times never going back.

    The files' counts include the latched samples repeated at the head of each split, which the
    timeline emits once: replayed = stated - repeats. Also the per-key sequence tally (drops inside
    the recording) from the same pass."""
    tl = Timeline([manifest])
    tally = SequenceTally()
    n = backwards = 0
    last = -1
    try:
        stated = tl.message_count
        repeats = sum(len(f.repeats) for f in tl.files) if len(tl.files) > 1 else 0
        files = [{"path": str(f.path), "start_ns": f.start_ns, "end_ns": f.end_ns, "messages": f.message_count}
                 for f in tl.files]
        span: dict[str, list[int]] = {}
        for s in tl.samples():
            n += 1
            t = span.get(s.key)
            if t is None:
                span[s.key] = [s.log_time_ns, s.log_time_ns]
            else:
                t[1] = s.log_time_ns
            if s.log_time_ns < last:
                backwards += 1
            last = s.log_time_ns
            tally.add(s.key, s.sequence)
        duration_s = tl.duration_s
    finally:
        tl.close()
    return {"files": len(files), "messages_replayed": n, "messages_stated": stated, "latched_repeats": repeats,
            "count_matches": n == stated - repeats, "time_backwards": backwards, "monotonic": backwards == 0,
            "duration_s": duration_s, "sequences": tally.summary(), "per_key_count": dict(tally.count),
            "per_key_rate_hz": {k: (tally.count[k] - 1) / ((b - a) / 1e9) for k, (a, b) in span.items() if b > a},
            "per_key_span_s": {k: (b - a) / 1e9 for k, (a, b) in span.items() if b > a}}


def cpu_by_kind(t_s: list[float], cpu: dict[str, list[float]]) -> dict[str, float]:
    """Cores used over the soak, summed per kind of process (source, ffnn, ..., recorder)."""
    span = t_s[-1] - t_s[0] if len(t_s) > 1 else 0.0
    out: dict[str, float] = {}
    for label, v in cpu.items():
        if span > 0 and len(v) > 1 and v[-1] == v[-1] and v[0] == v[0]:
            kind = label.split("/")[-1]
            out[kind] = out.get(kind, 0.0) + (v[-1] - v[0]) / span
    return out


def per_robot_run_summaries(runs: dict[str, dict], robots_of: dict[str, list[str]]) -> dict[str, dict]:
    """Summaries of `softtwin run` processes serving several robots (robot -> {stage: counters}) as
    one per robot (label `<robot>/run`); a process without a summary gives its error to each robot."""
    out: dict[str, dict] = {}
    for label, doc in runs.items():
        robots = robots_of.get(label, [])
        if len(robots) < 2:
            out[label] = doc
            continue
        for r in robots:
            if "error" in doc and not isinstance(doc.get("error"), dict):
                out[f"{r}/run"] = dict(doc)
            else:
                out[f"{r}/run"] = doc.get(r) if isinstance(doc.get(r), dict) else {"error": f"no summary for {r}"}
    return out


def split_run_summaries(runs: dict[str, dict]) -> dict[str, dict[str, dict]]:
    """`softtwin run` summaries (label `<robot>/run` -> {stage or "source": counters}) as the stage
    layout's (layer -> `<robot>/<layer>` -> counters), so that one `drop_report` judges both: inside
    one process "received downstream" is the next stage's `in` against the previous one's `out`.
    A process without a summary gives its error to every layer of its robot."""
    out: dict[str, dict[str, dict]] = {}
    for label, doc in runs.items():
        robot = label.rsplit("/", 1)[0]
        if "error" in doc and not isinstance(doc.get("error"), dict):
            for layer in ("source", "ffnn", "shape", "skin"):
                out.setdefault(layer, {})[f"{robot}/{layer}"] = dict(doc)
            continue
        for layer, counters in doc.items():
            if isinstance(counters, dict):
                out.setdefault(layer, {})[f"{robot}/{layer}"] = counters
    return out


def _int(v) -> int:
    try:
        return int(v)
    except (TypeError, ValueError):
        return 0


def drop_report(robots: list[str], summaries: dict, mqtt_received: dict[str, int], timeline: dict,
                session_info: dict, data_key, mqtt_unparsed: int = 0) -> dict:
    """Every place a message can be lost, counted; `total` is what the zero-drop target is about.

    Counted: the stages' own drop/decode/step-error counters, the recorder's drops (its summary and the
    files' stats), sequence gaps inside the recording, poses the gateway sent that MQTT did not deliver,
    outputs of a stage that the next stage (or the gateway) did not take in, outputs of a stage
    that the recording lacks beyond its start-up head (numbers before a key's
    first recorded sample, reported as `head_missed`), and poses that reached MQTT but did not
    parse. The idle footage stage of `softtwin run` counts too (it should have nothing)."""
    stage_drops = {"dropped": 0, "decode_errors": 0, "step_errors": 0}
    for layer in ("source", "ffnn", "shape", "skin", "footage"):
        for s in summaries.get(layer, {}).values():
            for k in stage_drops:
                stage_drops[k] += _int(s.get(k))
    counts = timeline.get("per_key_count", {})
    seq = timeline.get("sequences", {})
    outputs = {"source": ("sensors/raw",), "ffnn": ("markers",), "shape": ("armature",), "skin": ("mesh",)}
    unrecorded, per_robot = 0, {}
    for r in robots:
        row = {}
        for layer, streams in outputs.items():
            s = summaries.get(layer, {}).get(f"{r}/{layer}", {})
            out = _int(s.get("out"))
            recorded = counts.get(data_key(r, streams[0]), 0)
            row[layer] = {"in": _int(s.get("in")), "out": out, "recorded": recorded}
        gw = summaries.get("gateway", {}).get("robots", {}).get(r, {})
        row["gateway"] = {"in": _int(gw.get("in")), "sent": _int(gw.get("sent")),
                          "refused": _int(gw.get("undecodable")) + _int(gw.get("invalid_pose")),
                          "mqtt_received": mqtt_received.get(r, 0),
                          "dropped_disconnected": _int(gw.get("mqtt", {}).get("dropped_disconnected"))}
        per_robot[r] = row
    head = _int(seq.get("head_missed"))
    for r, row in per_robot.items():
        for layer in outputs:
            unrecorded += max(0, row[layer]["out"] - row[layer]["recorded"])
    unrecorded = max(0, unrecorded - head)
    chain = (("source", "ffnn"), ("ffnn", "shape"), ("shape", "skin"))
    not_received = sum(max(0, row[up]["out"] - row[down]["in"]) for row in per_robot.values() for up, down in chain)
    not_received += sum(max(0, row["shape"]["out"] - row["gateway"]["in"]) for row in per_robot.values())
    mqtt_lost = sum(max(0, row["gateway"]["sent"] - row["gateway"]["mqtt_received"]) for row in per_robot.values())
    rec = summaries.get("recorder", {})
    rec_dropped = _int(rec.get("dropped"))
    files_dropped = _int((session_info.get("stats") or {}).get("dropped_total"))
    gaps = _int(seq.get("gaps"))
    total = (sum(stage_drops.values()) + rec_dropped + gaps + mqtt_lost + unrecorded + not_received + mqtt_unparsed
             + sum(row["gateway"]["dropped_disconnected"] + row["gateway"]["refused"] for row in per_robot.values()))
    return {"total": total, "stages": stage_drops, "recorder_dropped": rec_dropped,
            "recorder_error": rec.get("error"), "files_dropped_total": files_dropped,
            "sequence_gaps": gaps, "sequence_reordered": _int(seq.get("reordered")), "head_missed": head,
            "outputs_not_recorded": unrecorded, "outputs_not_received": not_received, "mqtt_lost": mqtt_lost,
            "mqtt_unparsed": mqtt_unparsed,
            "gateway_sent": sum(row["gateway"]["sent"] for row in per_robot.values()),
            "mqtt_received": sum(row["gateway"]["mqtt_received"] for row in per_robot.values()),
            "per_robot": per_robot}


def _ok(flag: bool) -> str:
    return "ok" if flag else "FAIL"


def _ms(v: float | None) -> str:
    """A latency from the histogram; its last bin holds everything later."""
    if v is None or v != v:
        return "-"
    top_ms = LATENCY_BINS * LATENCY_BIN_NS / 1e6
    return f">= {top_ms - LATENCY_BIN_NS / 1e6:.0f} ms" if v >= top_ms - LATENCY_BIN_NS / 1e6 else f"{v:.2f} ms"


def _x(v) -> str:
    return "-" if v is None else f"{v:.2f}x"


def format_soak(r: dict) -> str:
    c, m, d, tl = r["config"], r["machine"], r["drops"], r["timeline"]
    w = r["memory_worst"]
    early = [f"  STOPPED EARLY {r['stopped_early']}"] if r.get("stopped_early") else []
    per = c.get("robots_per_process", 1)
    layout = {"robot": "layout robot (one softtwin run process per robot)" if per == 1 else
              f"layout robot (one softtwin run process per {per} robots)",
              "stage": "layout stage (source/ffnn/shape/skin processes per robot)"}[c.get("layout", "stage")]
    lat = r.get("mqtt_latency", {})
    lines = [f"softtwin bench soak: {c['robots']} robots x {c['rate_hz']:g} Hz, {layout}, "
             f"recorder split every {c['split_minutes']:g} min, gateway -> mosquitto, {c['minutes']:g} min "
             f"({m['cpus']} CPUs, load average {m['load_avg_1min_at_start']:.1f} at start, median "
             f"{m['load_avg_1min_median']:.1f}, {m['load_avg_1min_at_end']:.1f} at end)",
             f"  drops                 {d['total']:>10}  {_ok(d['total'] == 0)}  (stages {d['stages']}, recorder "
             f"{d['recorder_dropped']}, sequence gaps {d['sequence_gaps']}, "
             f"not recorded {d['outputs_not_recorded']}, not received downstream {d['outputs_not_received']}, "
             f"MQTT lost {d['mqtt_lost']} of {d['gateway_sent']} sent, {d.get('mqtt_unparsed', 0)} unparsed; "
             f"start-up head {d['head_missed']})",
             f"  sensor -> MQTT        p50 {_ms(lat.get('p50_ms'))}, p99 {_ms(lat.get('p99_ms'))} (every pose, at this "
             f"load; {lat.get('slow_parsed', 0)} stamps by the full JSON parse"
             + (f"; subscriber's link lost: {lat['link_error']})" if lat.get("link_error") else ")"),
             f"  memory growth (worst) {w['growth_pct']:>+9.1f} %  {_ok(w['growth_pct'] < TARGETS['rss_growth_pct'])}  "
             f"({w['process']}: {w['first_mib']:.1f} -> {w['last_mib']:.1f} MiB; "
             f"medians of {r['memory_window_s']:.0f} s "
             f"windows from {r.get('memory_warmup_s', c.get('warmup_s') or 0):.0f} s, {r['memory_samples']} samples of "
             f"{len(r['memory'])} processes)",
             "  RSS max per split period (MiB): " + "; ".join(
                 f"{label} " + ", ".join(f"{x:.0f}" for x in mem.get("max_by_split_mib", []))
                 for label, mem in sorted(r["memory"].items()) if label in ("recorder", "gateway") or
                 label.endswith("/run")),
             f"  source rate           {r['source_rate_hz']['median']:>10.1f} Hz median per robot (min "
             f"{r['source_rate_hz']['min']:.1f}, target {c['rate_hz']:g}; "
             f"{r['source_rate_hz']['recorded_median']:.1f} Hz "
             f"recorded); cores used: "
             + ", ".join(f"{k} {v:.2f}" for k, v in sorted(r["cpu_cores_by_kind"].items())),
             "  growth by kind (max)  " + ", ".join(f"{k} {v:+.1f} %" for k, v in
                                                     sorted(r["memory_by_kind_max_growth_pct"].items())),
             f"  split files           {len(r['splits']):>10}  {_ok(r['all_splits_readable'])}  "
             "(mcap reader + softtwin "
             f"info; {sum(f['size_mb'] for f in r['splits']):.0f} MB, "
             f"{sum(f['messages_read'] for f in r['splits'])} messages)",
             f"  one timeline          {tl.get('messages_replayed', 0):>10}  "
             f"{_ok(bool(tl.get('count_matches')) and bool(tl.get('monotonic')))}  (stated "
             f"{tl.get('messages_stated')}, {tl.get('time_backwards')} steps back in time, "
             f"{tl.get('latched_repeats')} latched repeats emitted once, {tl.get('duration_s', 0):.0f} s)"]
    bare, ratio = r.get("bare"), r.get("bare_ratios") or {}
    if bare:
        cores = bare["cores"]
        lines.append(f"  bare libraries, same streams ({bare['seconds']:g} s: Zenoh publisher, mcap Writer, paho "
                     f"relay): sources {bare['source_rate_hz']['median']:.1f} Hz, {bare['recorded']} recorded, "
                     f"{bare['mqtt_received']} of {bare['relayed']} over MQTT; cores publisher "
                     f"{cores['publisher']:.2f}, "
                     f"recorder {cores['recorder']:.2f}, relay {cores['relay']:.2f}; ours/bare cores: "
                     + ", ".join(f"{k} {_x(ratio.get(k))}" for k in ("run", "recorder", "gateway"))
                     + f"; source rate {_x(ratio.get('source_rate'))}")
    lines[1:1] = early
    for f in r["splits"]:
        lines.append(f"    {Path(f['path']).name}: {f['messages_read']} messages, {f['size_mb']:.1f} MB, "
                     f"{_ok(f['readable'])}")
    return "\n".join(lines)
