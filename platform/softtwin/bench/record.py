"""`softtwin bench record`: recorder and replayer figures beside the bare mcap writer, in one run."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from mcap.writer import CompressionType, Writer

from softtwin.bench.ports import free_port
from softtwin.bus.session import BusConfig, open_session
from softtwin.msgs import SchemaRegistry
from softtwin.record.recorder import Recorder, RecorderConfig
from softtwin.record.writer import WriterConfig


def bare_mcap(path: Path, count: int, size: int, compression: str) -> dict:
    """The ceiling: the mcap writer alone on the same payloads."""
    comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[compression]
    payload = np.random.default_rng(size).bytes(size)
    t0 = time.perf_counter()
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=256 * 1024, compression=comp)
        w.start()
        cid = w.register_channel("softtwin/bench/blast", "zenoh/bytes", 0)
        for i in range(count):
            w.add_message(cid, i, payload, i, i)
        w.finish()
    dt = time.perf_counter() - t0
    return {"msg_per_s": count / dt, "mb_per_s": count * size / dt / 1e6}


def disk_write_fsync(path: Path, total_bytes: int) -> dict:
    """What the disk takes: sequential 1 MiB writes, fsynced once a second like the recorder."""
    block = np.random.default_rng(1).bytes(1 << 20)
    t0 = last = time.perf_counter()
    with open(path, "wb") as f:
        for _ in range(max(1, total_bytes >> 20)):
            f.write(block)
            if time.perf_counter() - last >= 1.0:
                f.flush()
                os.fsync(f.fileno())
                last = time.perf_counter()
        f.flush()
        os.fsync(f.fileno())
    dt = time.perf_counter() - t0
    path.unlink()
    return {"mb_per_s": total_bytes / dt / 1e6}


def recorder_over_zenoh(folder: Path, count: int, size: int, compression: str, fsync: bool = True) -> dict:
    """`Recorder` in this process, fed by a publisher process over loopback TCP."""
    os.sync()
    port = free_port()
    session = open_session(BusConfig(listen=(f"tcp/127.0.0.1:{port}",), multicast=False))
    out = folder / f"bench-{size}-{compression}.mcap"
    out = out.with_name(out.stem + ("" if fsync else "-nofsync") + ".mcap")
    cfg = RecorderConfig(writer=WriterConfig(output=out, compression=compression, fsync=fsync),
                         keyexprs=("softtwin/bench/**",), query_latched_timeout_s=0.05)
    rec = Recorder(session, cfg, SchemaRegistry.default())
    env = dict(os.environ)
    proc = subprocess.Popen([sys.executable, "-m", "softtwin.bench.blast", "--connect", f"tcp/127.0.0.1:{port}",
                             "--count", str(count), "--size", str(size)], stdout=subprocess.PIPE, env=env, text=True)
    first = None
    while first is None and proc.poll() is None:
        if rec.status()["received"]:
            first = time.perf_counter()
        time.sleep(0.0005)
    first = first or time.perf_counter()
    while rec.status()["written"] + rec.status()["dropped"] < count and proc.poll() is None:
        time.sleep(0.001)
    deadline = time.monotonic() + 30
    while rec.status()["written"] + rec.status()["dropped"] < count and time.monotonic() < deadline:
        time.sleep(0.001)
    last = time.perf_counter()
    sent = json.loads(proc.communicate(timeout=60)[0].strip().splitlines()[-1])
    st = rec.status()
    rec.stop()
    session.close()
    dt = max(last - first, 1e-9)
    return {"msg_per_s": st["written"] / dt, "mb_per_s": st["written"] * size / dt / 1e6,
            "written": st["written"], "dropped": st["dropped"], "sent": sent.get("sent_per_key"),
            "queue_high_water": rec.queue_high_water}


def replay_lateness(folder: Path, rate_hz: float = 1000.0, seconds: float = 5.0) -> dict:
    """Replay a 1 kHz recording into a live session and measure the player's lateness."""
    from softtwin.replay.player import Player, ReplayConfig
    from softtwin.replay.timeline import Timeline

    path = folder / "lateness.mcap"
    n = int(rate_hz * seconds)
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=256 * 1024)
        w.start()
        cid = w.register_channel("softtwin/bench/lateness", "zenoh/bytes", 0)
        for i in range(n):
            t = 1_700_000_000_000_000_000 + int(i * 1e9 / rate_hz)
            w.add_message(cid, t, bytes(64), t, i)
        w.finish()
    port = free_port()
    pub_session = open_session(BusConfig(listen=(f"tcp/127.0.0.1:{port}",), multicast=False))
    sub_session = open_session(BusConfig(connect=(f"tcp/127.0.0.1:{port}",), listen=(), multicast=False))
    got = []
    sub = sub_session.declare_subscriber("softtwin/bench/**", lambda s: got.append(time.perf_counter()))
    time.sleep(0.3)
    timeline = Timeline([path])
    player = Player(pub_session, timeline, ReplayConfig())
    player.run()
    time.sleep(0.2)
    lat = player.lateness_summary()
    sub.undeclare()
    player.close()
    timeline.close()
    sub_session.close()
    pub_session.close()
    return {**lat, "published": player.published, "received": len(got), "rate_hz": rate_hz}


def seek_time(folder: Path, size_gb: float) -> dict:
    """Time to the first message after a seek into the middle of a large recording."""
    from softtwin.replay.timeline import Timeline

    path = folder / "big.mcap"
    payload_size = 4096
    n = int(size_gb * 1e9 / payload_size)
    rng = np.random.default_rng(0)
    block = rng.bytes(payload_size * 16)
    t0 = time.perf_counter()
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=256 * 1024, compression=CompressionType.NONE)
        w.start()
        cids = [w.register_channel(f"softtwin/bench/k{k}", "zenoh/bytes", 0) for k in range(4)]
        for i in range(n):
            t = 1_700_000_000_000_000_000 + i * 1_000_000
            off = (i % 16) * payload_size
            w.add_message(cids[i % 4], t, block[off:off + payload_size], t, i)
        w.finish()
    write_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    timeline = Timeline([path])
    open_s = time.perf_counter() - t0
    middle = timeline.start_ns + (timeline.end_ns - timeline.start_ns) // 2
    t0 = time.perf_counter()
    state = timeline.latest_before(middle)
    first = next(iter(timeline.samples(middle)))
    seek_s = time.perf_counter() - t0
    timeline.close()
    size = path.stat().st_size
    path.unlink()
    return {"file_gb": size / 1e9, "messages": n, "write_s": write_s, "open_s": open_s,
            "seek_to_first_ms": seek_s * 1e3, "state_keys": len(state), "first_at_ns": first.log_time_ns - middle}


def run_record_bench(small_count: int = 300_000, big_count: int = 400, seek_gb: float = 1.0,
                     folder: Path | None = None, progress=print) -> dict:
    with tempfile.TemporaryDirectory(dir=folder) as tmp:
        tmp = Path(tmp)
        results: dict = {}
        progress("disk: sequential writes with fsync once a second ...")
        results["disk_fsync"] = disk_write_fsync(tmp / "disk.bin", big_count << 20)
        for label, count, size, comp, fsync in (("64B zstd", small_count, 64, "zstd", True),
                                                ("1MiB zstd", big_count, 1 << 20, "zstd", True),
                                                ("1MiB none", big_count, 1 << 20, "none", True),
                                                ("1MiB zstd no-fsync", big_count, 1 << 20, "zstd", False)):
            progress(f"record {label}: bare mcap writer ...")
            bare = bare_mcap(tmp / "bare.mcap", count, size, comp)
            (tmp / "bare.mcap").unlink()
            progress(f"record {label}: recorder over Zenoh from another process ...")
            rec = recorder_over_zenoh(tmp, count, size, comp, fsync)
            results[label] = {"bare_mcap": bare, "recorder": rec, "ratio": rec["msg_per_s"] / bare["msg_per_s"]}
        progress("replay lateness at 1 kHz ...")
        results["replay_1khz"] = replay_lateness(tmp)
        progress(f"seek into the middle of a {seek_gb:g} GB recording ...")
        results["seek"] = seek_time(tmp, seek_gb)
    return results
