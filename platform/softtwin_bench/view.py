"""`softtwin bench view`: the Rerun viewer's two speed targets, measured.

a. **convert**: `softtwin view REC.mcap --save out.rrd` of a recording (`--recording`, e.g. a 20 s
   `softtwin demo`) or of a generated demo-like one of `minutes` (10 by default), and `rerun mcap
   convert` of the same file in the same run: the ratio to real time (target: 50 x on one core, the
   conversion's CPU time; its wall time beside it), to Rerun's converter, the .rrd against the MCAP
   (target: no larger) and the peak memory of each process. A generated recording is made
   fast, not in real time: the virtual actuator is stepped through the real stage cores
   (`runner.make_core`: ffnn, shape, skin, footage) into a `SessionWriter`, with the demo's
   streams and rates: sensors, truth markers and armature at the profile's rate, markers,
   spline, armature, the 10 k-vertex mesh at its rate limit (mesh topology once), camera JPEG
   frames at 30 fps with the footage stage's markers, and per-stage diagnostics once a second
   (sample time). Then the conversion runs as a separate `softtwin view` process and is timed.
m. **memory**: `softtwin view --save` of `--recording` and of copies of it stretched to `minutes` / 6 and
   `minutes` (`stretch_recording`: the same chunks again and again, times and header stamps shifted; e.g.
   `--minutes 60` for an hour at the demo's rates and bytes): peak RSS, conversion CPU and .rrd size of each,
   to read memory against length.
b. **live**: the pipeline's sensor-to-armature latency with and without a live viewer, in one
   run. `softtwin stage ffnn|shape|skin` as processes (the skin at 100 k vertices, mesh at 30 Hz),
   sensor frames fed from this process and the armature subscribed here, as `softtwin bench
   pipeline` (c) does; phases alternate between no viewer and `softtwin view --live --save`
   (or `--serve`: the served web viewer's gRPC sink, no disk) (connected to every process) logging
   everything, the 100 k mesh included. Reported: latency p50/p99 of each condition, their ratio
   (target: at most 1.2), the viewer's achieved mesh rate, its drops and its CPU use.
"""

from __future__ import annotations

import json
import os
import re
import struct
import subprocess
import sys
import tempfile
import tempfile as _tf
import time
import uuid
from pathlib import Path
from typing import Callable

import numpy as np
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.reader import make_reader
from mcap.records import (
    AttachmentIndex,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    MetadataIndex,
    Statistics,
)
from tqdm import tqdm

from softtwin import keys
from softtwin.bus.attachment import seq_attachment
from softtwin.bus.diagnostics import StageCounters
from softtwin.bus.session import BusConfig, open_session
from softtwin.mcapio.records import MAGIC
from softtwin.msgs import SchemaRegistry, header, type_from_encoding
from softtwin.pipeline.model_setup import ensure_model
from softtwin.profiles import load_profile
from softtwin.record.writer import Received, SessionWriter, WriterConfig
from softtwin.replay.timeline import Timeline, _channel_of
from softtwin.sim.actuator import VirtualActuator
from softtwin.view.mcapscan import _HEAD, _MSG, _Buffers, _chunk
from softtwin.view.serve import rerun_executable
from softtwin_bench.pipeline import _Feeder, _Inputs, _paced_run, _wait_ready, profile_arg
from softtwin_bench.procs import StageProcs, collect_summary, endpoint, interrupt, listen_ports


# ---------------------------------------------------------------------------------------------- (a)
def generate_demo_recording(path: Path, minutes: float, model: Path, *, profile_name: str = "bellows-finger",
                            robot: str = "f1", mesh_vertices: int = 10_000, camera_fps: float = 30.0,
                            seed: int = 0, progress: bool = True) -> dict:
    """A demo-like recording of `minutes` of sample time, as fast as the cores run (see module doc)."""
    # lazy: pulls in scipy
    from softtwin.pipeline.runner import make_core
    from softtwin.rigs.bellows import BELLOWS_STAGES
    from softtwin.rigs.config import PipelineConfig
    from softtwin.sim.camera import CameraRenderer, FrameClock, encode_jpeg
    from softtwin.sources.live import sensor_frame, truth_messages

    profile = load_profile(profile_name)
    reg = SchemaRegistry.default()
    config = PipelineConfig(source="sim", model_path=Path(model), mesh_vertices=mesh_vertices,
                            camera_fps=camera_fps, seed=seed)
    cores = {name: make_core(name, profile, config) for name in BELLOWS_STAGES}
    counters = {name: StageCounters(name, robot) for name in BELLOWS_STAGES}
    meta = {"profile": profile.name, "robot": robot, "generator": "softtwin bench view",
            "pipeline": json.dumps({"source": "sim", "model": str(model), "mesh_vertices": mesh_vertices})}
    writer = SessionWriter(WriterConfig(output=path, fsync=False), reg, str(uuid.uuid4()), meta)
    seqs: dict[str, int] = {}
    encodings: dict[str, tuple[str, str]] = {}
    t0 = 1_800_000_000_000_000_000
    rate_hz = profile.sensor_rate_hz
    n = int(round(minutes * 60 * rate_hz))
    dt_ns = int(1e9 / rate_hz)
    clock_start = time.perf_counter_ns()

    def emit(stream: str, message: dict, t_sample_ns: int, log_ns: int) -> bytes:
        key = keys.data_key(robot, stream)
        if key not in encodings:
            type_name = keys.stream(stream).type_name
            encodings[key] = (type_name, reg.zenoh_encoding(type_name))
        type_name, encoding = encodings[key]
        payload = reg.encode(type_name, message)
        seq = seqs.get(key, 0)
        seqs[key] = seq + 1
        writer.write(Received(log_ns, key, payload, encoding, seq_attachment(seq), t_sample_ns))
        return payload

    def run(stage: str, payload: bytes, t_ns: int, tick_clock: int) -> dict:
        """Decode the input as a node does, step, record the counters, emit the outputs; log time = sample
        time + the compute time spent so far in this tick (a plausible receive time)."""
        core, c, spec = cores[stage], counters[stage], BELLOWS_STAGES[stage]
        c.record_in()
        message = reg.decode(keys.stream(spec.input_stream).type_name, payload)
        s0 = time.perf_counter_ns()
        out = core.step(message)
        step_us = (time.perf_counter_ns() - s0) / 1e3
        if out is None:
            c.record_no_output(step_us)
            return {}
        outputs = {spec.output_streams[0]: out} if len(spec.output_streams) == 1 else out
        log_ns = t_ns + (time.perf_counter_ns() - tick_clock)
        sent = {name: emit(name, m, t_ns, log_ns) for name, m in outputs.items() if m is not None}
        c.record_out(step_us, (log_ns - t_ns) / 1e3)
        return sent

    act = VirtualActuator(profile, seed=seed)
    camera = CameraRenderer(seed=seed) if camera_fps > 0 else None
    frames = FrameClock(camera_fps, t0) if camera_fps > 0 else None
    emit("mesh/topology", cores["skin"].topology_message(header(t0, "base")), t0, t0)
    next_diag = t0 + 1_000_000_000
    bar = tqdm(total=n, unit="frame", desc="generate", disable=not progress, mininterval=1.0, leave=False)
    try:
        for i in range(n):
            t_ns = t0 + i * dt_ns
            tick = time.perf_counter_ns()
            sample = act.step_auto(1.0 / rate_hz, t_ns=t_ns)
            raw = emit("sensors/raw", sensor_frame(profile, t_ns, i, sample.counts, "sim"), t_ns, t_ns)
            for name, msg in truth_messages(profile, sample).items():
                emit(name, msg, t_ns, t_ns)
            markers = run("ffnn", raw, t_ns, tick).get("markers")
            if markers is not None:
                armature = run("shape", markers, t_ns, tick).get("armature")
                if armature is not None:
                    run("skin", armature, t_ns, tick)
            if camera is not None and frames.due(t_ns):
                jpeg = encode_jpeg(camera.render_sample(sample).image, 90)
                image = emit("camera/image", {"header": header(t_ns, "camera"), "format": "jpeg", "data": jpeg},
                             t_ns, t_ns + (time.perf_counter_ns() - tick))
                run("footage", image, t_ns, tick)
            if t_ns >= next_diag:
                for name, c in counters.items():
                    body = c.snapshot(1.0)
                    body["header"] = header(t_ns, robot)
                    emit(f"diag/{name}", body, t_ns, t_ns + (time.perf_counter_ns() - tick))
                next_diag += 1_000_000_000
            bar.update(1)
    finally:
        bar.close()
        files = writer.finish({})
    return {"file": str(files[0]), "minutes": minutes, "messages": int(writer.written_total),
            "bytes": sum(Path(f).stat().st_size for f in files),
            "generate_s": (time.perf_counter_ns() - clock_start) / 1e9,
            "per_stream": {k.split("/", 2)[2]: v for k, v in sorted(writer.written.items())}}


def _run_measured(cmd: list[str]) -> dict:
    """Run `cmd` to completion: wall time, CPU time (user + system, every thread) and peak RSS of the child."""
    with _tf.TemporaryFile() as out, _tf.TemporaryFile() as err:
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=out, stderr=err, stdin=subprocess.DEVNULL)
        _pid, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t0
        proc.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        err.seek(0)
        stdout, stderr = out.read().decode(errors="replace"), err.read().decode(errors="replace")
    if proc.returncode != 0:
        raise RuntimeError(f"{Path(cmd[0]).name} failed ({proc.returncode}): {stderr.strip()[-400:]}")
    return {"wall_s": wall, "cpu_s": usage.ru_utime + usage.ru_stime, "peak_rss_bytes": usage.ru_maxrss * 1024,
            "stdout": stdout}


def time_conversion(recording: Path, out: Path, *, rerun: bool = True) -> dict:
    """`softtwin view REC --save OUT` and `rerun mcap convert REC -o OUT2`, each as its own process, on the same
    file in the same run: wall and CPU time, peak memory, output size. The conversion's own time (from its
    summary line: reading, decoding, logging and flushing, without interpreter start-up and imports) gives the
    ratio to real time; process wall times give the comparison with Rerun's converter."""
    tl = Timeline([recording])
    try:
        duration_s, messages = tl.duration_s, tl.message_count
    finally:
        tl.close()
    ours = _run_measured([sys.executable, "-m", "softtwin", "view", str(recording), "--save", str(out),
                          "--no-progress"])
    m = re.search(r" in ([0-9.]+) s, ([0-9.]+) s CPU \(recording", ours["stdout"])
    convert_s, convert_cpu_s = (float(m.group(1)), float(m.group(2))) if m else (ours["wall_s"], ours["cpu_s"])
    result = {"recording_s": duration_s, "messages": messages, "mcap_bytes": recording.stat().st_size,
              "convert_s": convert_s, "convert_cpu_s": convert_cpu_s, "x_real_time_cpu": duration_s / convert_cpu_s,
              "wall_s": ours["wall_s"], "cpu_s": ours["cpu_s"],
              "peak_rss_bytes": ours["peak_rss_bytes"], "rrd_bytes": out.stat().st_size,
              "x_real_time": duration_s / convert_s, "x_real_time_process": duration_s / ours["wall_s"],
              "view_output": ours["stdout"].strip().splitlines()[0] if ours["stdout"] else ""}
    exe = rerun_executable() if rerun else None
    if exe is not None:
        theirs_out = out.with_name(out.stem + "-rerun-mcap.rrd")
        theirs = _run_measured([exe, "mcap", "convert", str(recording), "-o", str(theirs_out)])
        result["rerun_mcap_convert"] = {"wall_s": theirs["wall_s"], "cpu_s": theirs["cpu_s"],
                                        "peak_rss_bytes": theirs["peak_rss_bytes"],
                                        "rrd_bytes": theirs_out.stat().st_size,
                                        "x_real_time": duration_s / theirs["wall_s"],
                                        "x_real_time_cpu": duration_s / theirs["cpu_s"] if theirs["cpu_s"]
                                        else float("nan")}
        theirs_out.unlink(missing_ok=True)
        # the conversion (ours without interpreter start-up and imports) against Rerun's whole process, and
        # process against process
        result["vs_rerun_convert_cpu"] = convert_cpu_s / theirs["cpu_s"] if theirs["cpu_s"] else float("nan")
        result["vs_rerun_convert_wall"] = convert_s / theirs["wall_s"]
        result["vs_rerun_wall"] = ours["wall_s"] / theirs["wall_s"]
        result["vs_rerun_cpu"] = ours["cpu_s"] / theirs["cpu_s"] if theirs["cpu_s"] else float("nan")
    return result


def stretch_recording(src: Path, dst: Path, minutes: float, *, level: int = 1) -> dict:
    """A long recording made of `src` repeated end to end: every chunk again and again with its message log and
    publish times, and the header stamps of its CDR payloads, shifted by the source's length (rounded up to whole
    seconds) each time; schemas, channels, session metadata and attachments copied once. The streams, their rates
    and their bytes are the source's, at any length, written as fast as zstd compresses (no pipeline to run).
    """
    # lazy: loaded only when this runs
    import math

    reg = SchemaRegistry.default()
    t0 = time.perf_counter()
    with open(src, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        attachments = list(reader.iter_attachments())
        metadata = list(reader.iter_metadata())
        stats = summary.statistics
        period_s = math.ceil((stats.message_end_time - stats.message_start_time) / 1e9 + 0.05)
        reps = max(1, math.ceil(minutes * 60 / period_s))
        stamped = set()  # channels whose payload starts with a std_msgs/Header: the stamp is shifted too
        for cid, ch in summary.channels.items():
            type_name = type_from_encoding(_channel_of(ch, summary.schemas.get(ch.schema_id)).encoding)
            if type_name and reg.definition(type_name).fields[:1] and \
                    reg.definition(type_name).fields[0].type.base == "std_msgs/msg/Header":
                stamped.add(cid)
        buffers = _Buffers()
        chunks = []  # (data, record offsets, log-time offsets, stamp offsets, per-channel (offset, log) lists)
        for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            compression, usize, comp = _chunk(buffers.read(fh, ci.chunk_start_offset, ci.chunk_length))
            data = bytes(buffers.decompress(compression, comp, usize))
            offs, stamps, per_channel = [], [], {}
            pos = 0
            while pos < len(data):
                op, length = _HEAD.unpack_from(data, pos)
                if op == 0x05:
                    cid, _seq, log_ns, _pub = _MSG.unpack_from(data, pos + 9)
                    offs.append(pos)
                    per_channel.setdefault(cid, []).append((log_ns, pos))
                    if cid in stamped and length >= 22 + 12:
                        stamps.append(pos + 9 + 22 + 4)
                pos += 9 + length
            chunks.append((data, np.asarray(offs, dtype=np.int64), np.asarray(stamps, dtype=np.int64), per_channel,
                           ci.message_start_time, ci.message_end_time))
    u64 = np.arange(8)
    i32 = np.arange(4)
    cctx = zstandard.ZstdCompressor(level=level)
    counts: dict[int, int] = {}
    chunk_indexes = []
    total = 0
    with open(dst, "wb") as out:
        b = RecordBuilder()
        out.write(MAGIC)
        Header("", "softtwin bench view (stretched)").write(b)
        for schema in summary.schemas.values():
            schema.write(b)
        for ch in summary.channels.values():
            ch.write(b)
        out.write(b.end())
        meta_idx, att_idx = [], []
        for a in attachments:
            start = out.tell()
            a.write(b)
            out.write(b.end())
            att_idx.append(AttachmentIndex(start, out.tell() - start, a.log_time, a.create_time, len(a.data), a.name,
                                           a.media_type))
        for m in metadata:
            start = out.tell()
            m.write(b)
            out.write(b.end())
            meta_idx.append(MetadataIndex(start, out.tell() - start, m.name))
        for rep in range(reps):
            shift_ns, shift_s = rep * period_s * 1_000_000_000, rep * period_s
            for data, offs, stamps, per_channel, t_start, t_end in chunks:
                buf = np.frombuffer(bytearray(data), dtype=np.uint8)
                for at in (15, 23):  # log and publish time of each message record
                    idx = offs[:, None] + (at + u64)
                    buf[idx] = (buf[idx].copy().view("<u8") + np.uint64(shift_ns)).view(np.uint8).reshape(-1, 8)
                if len(stamps):
                    idx = stamps[:, None] + i32
                    buf[idx] = (buf[idx].copy().view("<i4") + np.int32(shift_s)).view(np.uint8).reshape(-1, 4)
                raw = buf.tobytes()
                comp = cctx.compress(raw)
                start = out.tell()
                head = struct.pack("<QQQI", t_start + shift_ns, t_end + shift_ns, len(raw), 0)
                comp_name = b"zstd"
                body = head + struct.pack("<I", len(comp_name)) + comp_name + struct.pack("<Q", len(comp))
                out.write(struct.pack("<BQ", 0x06, len(body) + len(comp)))
                out.write(body)
                out.write(comp)
                chunk_len = out.tell() - start
                mi_offsets = {}
                mi_start = out.tell()
                for cid, recs in per_channel.items():
                    pairs = np.asarray(recs, dtype=np.uint64)
                    pairs[:, 0] += np.uint64(shift_ns)
                    mi_offsets[cid] = out.tell()
                    payload = struct.pack("<HI", cid, pairs.nbytes) + pairs.astype("<u8").tobytes()
                    out.write(struct.pack("<BQ", 0x04, len(payload)))
                    out.write(payload)
                    counts[cid] = counts.get(cid, 0) + len(recs)
                    total += len(recs)
                chunk_indexes.append(ChunkIndex(chunk_len, start, "zstd", len(comp), t_end + shift_ns,
                                                out.tell() - mi_start, mi_offsets, t_start + shift_ns, len(raw)))
        DataEnd(0).write(b)
        out.write(b.end())
        summary_start = out.tell()
        for schema in summary.schemas.values():
            schema.write(b)
        for ch in summary.channels.values():
            ch.write(b)
        shift_end = (reps - 1) * period_s * 1_000_000_000
        Statistics(len(attachments), len(summary.channels), counts, len(chunk_indexes), total,
                   stats.message_end_time + shift_end, stats.message_start_time, len(metadata),
                   len(summary.schemas)).write(b)
        for x in (*meta_idx, *att_idx, *chunk_indexes):
            x.write(b)
        out.write(b.end())
        Footer(summary_start, 0, 0).write(b)
        out.write(b.end())
        out.write(MAGIC)
    return {"file": str(dst), "source": str(src), "minutes": reps * period_s / 60, "repeats": reps,
            "messages": total, "bytes": dst.stat().st_size, "generate_s": time.perf_counter() - t0}


def memory_vs_length(recording: Path, minutes: float, work: Path, say: Callable[[str], None]) -> dict:
    """`softtwin view --save` of `recording` and of copies stretched to `minutes` / 6 and `minutes`
    (`stretch_recording`): peak RSS, conversion CPU and the .rrd of each, so memory can be read against length."""
    rows = []
    for m in (None, minutes / 6, minutes):
        if m is None:
            path = recording
        else:
            path = work / f"stretched-{m:g}min.mcap"
            say(f"(m) stretching {recording.name} to {m:g} min ...")
            gen = stretch_recording(recording, path, m)
        say(f"(m) softtwin view {path.name} --save ...")
        r = time_conversion(path, work / "memory.rrd", rerun=False)
        r["file"] = str(path)
        if m is not None:
            r["generate_s"] = gen["generate_s"]
        rows.append(r)
        (work / "memory.rrd").unlink(missing_ok=True)
        if m is not None:
            path.unlink(missing_ok=True)
    return {"rows": rows}


# ---------------------------------------------------------------------------------------------- (b)
def _cpu_s(pid: int) -> float:
    """Utime + stime of a live process, in seconds (from /proc)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


def _viewer_phase(feeder, robots, counts, rate_hz, seconds, viewer_cmd: list[str], rrd: Path, sink: str) -> dict:
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    sink_args = ["--save", str(rrd)] if sink == "save" else ["--serve", "--web-port", "0", "--grpc-port", "0"]
    view = subprocess.Popen([*viewer_cmd, *sink_args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env)
    try:
        deadline = time.monotonic() + 60
        while True:  # up when it says so, then a second to get the latched topology and a steady state
            line = view.stderr.readline()
            if "Ctrl-C to stop" in line:
                break
            if (not line and view.poll() is not None) or time.monotonic() > deadline:
                raise RuntimeError(f"softtwin view --live did not start: {line.strip()} {view.stderr.read()[-400:]}")
        time.sleep(1.5)
        feeder.reset()
        cpu0, w0 = _cpu_s(view.pid), time.monotonic()
        result = _paced_run(feeder, robots, counts, rate_hz, seconds)
        cpu = (_cpu_s(view.pid) - cpu0) / (time.monotonic() - w0)
    finally:
        interrupt(view)
        summary, err = collect_summary(view, 60)
    if summary is None:
        raise RuntimeError(f"softtwin view --live gave no summary: {err.strip()[-400:]}")
    result["viewer"] = {**{k: summary[k] for k in ("received", "logged_messages", "mesh_logged", "mesh_hz",
                                                   "mesh_decimated", "dropped_replaced", "dropped_queue_full",
                                                   "undecodable", "seconds")},
                        "cpu_cores": cpu, "rrd_mb": rrd.stat().st_size / 1e6 if rrd.exists() else 0.0}
    rrd.unlink(missing_ok=True)
    return result


def run_live_bench(model: Path, *, profile_name: str = "bellows-finger", rate_hz: float = 120.0,
                   skin_mesh_rate_hz: float = 31.0, mesh_vertices: int = 100_000, phase_s: float = 10.0,
                   rounds: int = 3, startup_timeout_s: float = 90.0, workdir: Path, sink: str = "save",
                   say: Callable[[str], None] = lambda _m: None) -> dict:
    """Alternating phases without / with a live viewer on one pipeline (see module doc)."""
    profile = load_profile(profile_name)
    inputs = _Inputs(profile, model, n=500)
    robot = f"benchview{os.getpid() % 100000}"
    p_feed, p_ffnn, p_shape, p_skin, p_view = listen_ports(5)
    prof = profile_arg(profile)
    session = open_session(BusConfig(listen=(endpoint(p_feed),), multicast=False))
    procs = StageProcs()
    feeder = None
    phases: list[dict] = []
    try:
        feeder = _Feeder(session, [robot], profile, inputs.registry)
        common = ["--robot", robot, "--profile", prof, "--no-multicast"]
        procs.start("ffnn", ["ffnn", *common, "--model", str(model), "--listen", endpoint(p_ffnn),
                             "--connect", endpoint(p_feed)])
        procs.start("shape", ["shape", *common, "--listen", endpoint(p_shape), "--connect", endpoint(p_feed),
                              "--connect", endpoint(p_ffnn)])
        procs.start("skin", ["skin", *common, "--mesh-vertices", str(mesh_vertices), "--mesh-rate",
                             str(skin_mesh_rate_hz), "--listen", endpoint(p_skin), "--connect", endpoint(p_shape)])
        viewer_cmd = [sys.executable, "-m", "softtwin", "view", "--live", "--robot", robot, "--no-multicast",
                      "--listen", endpoint(p_view), "--max-mesh-hz", "30",
                      *[a for p in (p_feed, p_ffnn, p_shape, p_skin) for a in ("--connect", endpoint(p))]]
        _wait_ready(feeder, [robot], inputs.counts, procs, startup_timeout_s)
        time.sleep(2.0)  # the skin stage's first 100 k-vertex frames
        for k in range(rounds):
            for viewer in (False, True):
                say(f"  round {k + 1}/{rounds}: {'with' if viewer else 'without'} the live viewer, {phase_s:g} s ...")
                procs.check_alive()
                if viewer:
                    r = _viewer_phase(feeder, [robot], inputs.counts, rate_hz, phase_s, viewer_cmd,
                                      workdir / f"live-{k}.rrd", sink)
                else:
                    feeder.reset()
                    r = _paced_run(feeder, [robot], inputs.counts, rate_hz, phase_s)
                r["viewer_on"] = viewer
                r.pop("per_robot", None)
                phases.append(r)
    finally:
        if feeder is not None:
            feeder.close()
        stages = procs.stop()
        session.close()
    return {"rate_hz": rate_hz, "mesh_vertices": mesh_vertices, "viewer_sink": sink,
            "skin_mesh_rate_hz": skin_mesh_rate_hz,
            "phase_s": phase_s, "rounds": rounds, "phases": phases, "stages": stages, **_live_summary(phases)}


def _live_summary(phases: list[dict]) -> dict:
    """Latency of each condition over all its phases (from the per-phase percentiles' raw counts)."""
    out = {}
    for on in (False, True):
        ps = [p for p in phases if p["viewer_on"] == on]
        label = "with_viewer" if on else "without_viewer"
        out[label] = {"p50_us": float(np.median([p["latency"]["p50_us"] for p in ps])),
                      "p99_us": float(np.median([p["latency"]["p99_us"] for p in ps])),
                      "sent": sum(p["sent"] for p in ps), "dropped": sum(p["dropped"] for p in ps)}
        if on:
            v = [p["viewer"] for p in ps]
            out[label].update(mesh_hz=float(np.median([x["mesh_hz"] for x in v])),
                              mesh_logged=sum(x["mesh_logged"] for x in v),
                              viewer_drops=sum(x["dropped_replaced"] + x["dropped_queue_full"] for x in v),
                              mesh_decimated=sum(x["mesh_decimated"] for x in v),
                              viewer_cpu_cores=float(np.median([x["cpu_cores"] for x in v])))
    a, b = out["without_viewer"], out["with_viewer"]
    out["ratio_p50"] = b["p50_us"] / a["p50_us"] if a["p50_us"] else float("nan")
    out["ratio_p99"] = b["p99_us"] / a["p99_us"] if a["p99_us"] else float("nan")
    return out


# ---------------------------------------------------------------------------------------------- entry point
def run_view_bench(*, minutes: float = 10.0, recording: Path | None = None, model: Path | None = None,
                   parts: tuple[str, ...] = ("convert", "live"), phase_s: float = 10.0, rounds: int = 3,
                   rate_hz: float = 120.0, sink: str = "save",
                   say: Callable[[str], None] = lambda _m: None) -> dict:
    if sink not in ("save", "serve"):
        raise ValueError(f"the live viewer's sink is save or serve, not {sink!r}")
    unknown = set(parts) - {"convert", "live", "memory"}
    if unknown:
        raise ValueError(f"unknown bench part(s): {', '.join(sorted(unknown))}")
    result: dict = {"machine": {"cpus": os.cpu_count(), "load_avg_1min_start": os.getloadavg()[0]}}
    with tempfile.TemporaryDirectory(prefix="softtwin-bench-view-") as tmp:
        work = Path(tmp)
        needs_model = "live" in parts or recording is None or not Path(recording).exists()
        if model is None and needs_model:
            say("training a model on 300 virtual-actuator samples (once, into a temp folder) ...")
            model, _ = ensure_model(load_profile("bellows-finger"), work / "bench.onnx", n=300, say=lambda _m: None)
        if "convert" in parts:
            if recording is None or not Path(recording).exists():
                target = Path(recording) if recording is not None else work / "demo-10min.mcap"
                say(f"(a) generating a {minutes:g}-minute demo recording into {target} (as fast as the cores run) ...")
                result["recording"] = generate_demo_recording(target, minutes, model, progress=sys.stderr.isatty())
                recording = Path(result["recording"]["file"])
            say(f"(a) softtwin view {recording} --save ...")
            result["convert"] = time_conversion(Path(recording), work / "demo.rrd")
        if "memory" in parts:
            if recording is None or not Path(recording).exists():
                raise ValueError("--parts memory stretches an existing recording: give --recording R.mcap")
            result["memory"] = memory_vs_length(Path(recording), minutes, work, say)
        if "live" in parts:
            say(f"(b) sensor -> armature latency with and without softtwin view --live, {rounds} rounds ...")
            result["live"] = run_live_bench(Path(model), rate_hz=rate_hz, phase_s=phase_s, rounds=rounds,
                                            workdir=work, sink=sink, say=say)
    result["machine"]["load_avg_1min_end"] = os.getloadavg()[0]
    return result


def format_view_bench(r: dict) -> str:
    m = r.get("machine", {})
    lines = [f"machine: {m.get('cpus')} CPUs, load average (1 min) {m.get('load_avg_1min_start', float('nan')):.1f} "
             f"at the start, {m.get('load_avg_1min_end', float('nan')):.1f} at the end"]
    if "recording" in r:
        g = r["recording"]
        lines.append(f"recording generated: {g['minutes']:g} min, {g['messages']} messages, {g['bytes'] / 1e6:.0f} MB "
                     f"in {g['generate_s']:.0f} s")
    if "convert" in r:
        c = r["convert"]
        verdict = "meets" if c["x_real_time_cpu"] >= 50 else "BELOW"
        lines.append(f"(a) softtwin view --save: {c['messages']} messages of a {c['recording_s']:.1f} s recording: "
                     f"conversion {c['convert_s']:.2f} s wall = {c['x_real_time']:.0f} x real time, "
                     f"{c['convert_cpu_s']:.2f} s CPU = {c['x_real_time_cpu']:.0f} x real time on one core ({verdict} "
                     f"the target 50 x); process {c['wall_s']:.2f} s wall ({c['x_real_time_process']:.0f} x), "
                     f"{c['cpu_s']:.2f} s "
                     f"CPU, peak RSS {c['peak_rss_bytes'] / 2**20:.0f} MiB")
        size = "no larger than" if c["rrd_bytes"] <= c["mcap_bytes"] else "LARGER than"
        lines.append(f"    .rrd {c['rrd_bytes'] / 2**20:.1f} MiB, {size} the MCAP ({c['mcap_bytes'] / 2**20:.1f} MiB, "
                     f"{c['rrd_bytes'] / c['mcap_bytes']:.2f} x)")
        rr_ = c.get("rerun_mcap_convert")
        if rr_:
            lines.append(f"    rerun mcap convert, same file, same run: {rr_['wall_s']:.2f} s wall "
                         f"({rr_['x_real_time']:.0f} x real time), {rr_['cpu_s']:.2f} s CPU "
                         f"({rr_.get('x_real_time_cpu', float('nan')):.0f} x real time), peak RSS "
                         f"{rr_['peak_rss_bytes'] / 2**20:.0f} MiB, .rrd {rr_['rrd_bytes'] / 2**20:.1f} MiB "
                         f"({rr_['rrd_bytes'] / c['mcap_bytes']:.2f} x the MCAP)")
            lines.append(f"    softtwin / rerun: conversion {c.get('vs_rerun_convert_cpu', float('nan')):.2f} x the "
                         f"CPU time and {c.get('vs_rerun_convert_wall', float('nan')):.2f} x the wall time of rerun "
                         f"mcap convert; whole process (with Python start-up and imports) "
                         f"{c['vs_rerun_cpu']:.2f} x the CPU, {c['vs_rerun_wall']:.2f} x the wall time")
    if "memory" in r:
        lines.append("(m) memory against length, softtwin view --save (the recording, then stretched copies):")
        for row in r["memory"]["rows"]:
            lines.append(f"    {row['recording_s'] / 60:7.1f} min, {row['messages']:9d} messages, MCAP "
                         f"{row['mcap_bytes'] / 2**20:8.0f} MiB: peak RSS {row['peak_rss_bytes'] / 2**20:4.0f} MiB, "
                         f"conversion {row['convert_cpu_s']:.1f} s CPU = {row['x_real_time_cpu']:.0f} x real time, "
                         f".rrd {row['rrd_bytes'] / row['mcap_bytes']:.2f} x the MCAP")
    if "live" in r:
        lv = r["live"]
        a, b = lv["without_viewer"], lv["with_viewer"]
        lines.append("(b) sensor -> armature, process per stage, "
                     f"{lv['rate_hz']:g} Hz, skin {lv['mesh_vertices'] // 1000} k "
                     f"vertices, {lv['rounds']} x {lv['phase_s']:g} s each way; viewer: softtwin view --live "
                     f"--{lv.get('viewer_sink', 'save')}:")
        lines.append(f"    without viewer: p50 {a['p50_us'] / 1e3:.2f} ms, p99 {a['p99_us'] / 1e3:.2f} ms "
                     f"({a['dropped']} dropped of {a['sent']})")
        lines.append(f"    with viewer:    p50 {b['p50_us'] / 1e3:.2f} ms, p99 {b['p99_us'] / 1e3:.2f} ms "
                     f"({b['dropped']} dropped of {b['sent']})")
        lines.append(f"    ratio p50 {lv['ratio_p50']:.2f}, p99 {lv['ratio_p99']:.2f} (target <= 1.20); viewer: mesh "
                     f"{b['mesh_hz']:.1f} Hz logged ({b['mesh_logged']} frames), {b['viewer_drops']} dropped, "
                     f"{b['mesh_decimated']} decimated, {b['viewer_cpu_cores']:.2f} cores")
    return "\n".join(lines)
