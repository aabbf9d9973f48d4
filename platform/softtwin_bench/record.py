"""`softtwin bench record`: recorder and replayer figures beside the bare mcap writer, in one run.

Besides the blasts, the recorder's CPU per message at a realistic mixed load (the streams of N robots
at 100 Hz, in a `softtwin record` process) and its memory with a blocked writer and a full queue.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np
import zenoh
from mcap.writer import CompressionType, Writer

from softtwin import keys
from softtwin.bus.attachment import seq_attachment, wrap_replayed
from softtwin.bus.ports import free_port
from softtwin.bus.session import BusConfig, open_session
from softtwin.msgs import SchemaRegistry
from softtwin.record.recorder import Recorder, RecorderConfig
from softtwin.record.writer import DEFAULT_CHUNK_SIZE_BYTES, WriterConfig
from softtwin.replay.player import Player, ReplayConfig
from softtwin.replay.timeline import Timeline


def bare_mcap(path: Path, count: int, size: int, compression: str) -> dict:
    """The ceiling: the mcap writer alone on the same payloads."""
    comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[compression]
    payload = np.random.default_rng(size).bytes(size)
    t0 = time.perf_counter()
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=DEFAULT_CHUNK_SIZE_BYTES, compression=comp)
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


def _wait_written(rec: Recorder, count: int, proc: subprocess.Popen, timeout_s: float = 30.0) -> float:
    """perf_counter when `count` samples are written or dropped. Polled every 5 ms with one status call:
    status() takes the recorder's lock, and polling it every millisecond slowed the recorder down."""
    deadline = None
    while True:
        st = rec.status()
        if st["written"] + st["dropped"] >= count:
            return time.perf_counter()
        if proc.poll() is not None:
            deadline = deadline or time.monotonic() + timeout_s
            if time.monotonic() > deadline:
                return time.perf_counter()
        time.sleep(0.005)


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
    proc = _blast(port, count, size)
    first = None
    while first is None and proc.poll() is None:
        if rec.status()["received"]:
            first = time.perf_counter()
        time.sleep(0.0005)
    first = first or time.perf_counter()
    last = _wait_written(rec, count, proc)
    sent = json.loads(proc.communicate(timeout=60)[0].strip().splitlines()[-1])
    st = rec.status()
    rec.stop()
    session.close()
    dt = max(last - first, 1e-9)
    return {"msg_per_s": st["written"] / dt, "mb_per_s": st["written"] * size / dt / 1e6,
            "written": st["written"], "dropped": st["dropped"], "sent": sent.get("sent_per_key"),
            "queue_high_water": rec.queue_high_water}


def _blast(port: int, count: int, size: int) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "softtwin_bench.blast", "--connect", f"tcp/127.0.0.1:{port}",
                             "--count", str(count), "--size", str(size)], stdout=subprocess.PIPE, text=True)


def bare_zenoh_subscriber(count: int, size: int) -> dict:
    """The transport's floor: the same publisher process into a subscriber whose callback only counts
    (zenoh-python's default thread hand-off, as the recorder's), rate from first to last sample."""
    port = free_port()
    session = open_session(BusConfig(listen=(f"tcp/127.0.0.1:{port}",), multicast=False))
    seen = [0, 0.0, 0.0]

    def count_sample(_sample) -> None:
        now = time.perf_counter()
        if not seen[0]:
            seen[1] = now
        seen[0] += 1
        seen[2] = now

    sub = session.declare_subscriber("softtwin/bench/**", count_sample)
    proc = _blast(port, count, size)
    sent = json.loads(proc.communicate(timeout=120)[0].strip().splitlines()[-1])
    deadline = time.monotonic() + 10
    while seen[0] < count and time.monotonic() < deadline:
        time.sleep(0.01)
    sub.undeclare()
    session.close()
    dt = max(seen[2] - seen[1], 1e-9)
    return {"msg_per_s": seen[0] / dt, "mb_per_s": seen[0] * size / dt / 1e6, "received": seen[0],
            "publisher_msg_per_s": count / sent["elapsed_s"]}


def _lateness_file(path: Path, rate_hz: float, seconds: float) -> None:
    n = int(rate_hz * seconds)
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=DEFAULT_CHUNK_SIZE_BYTES)
        w.start()
        cid = w.register_channel("softtwin/bench/lateness", "zenoh/bytes", 0)
        for i in range(n):
            t = 1_700_000_000_000_000_000 + int(i * 1e9 / rate_hz)
            w.add_message(cid, t, bytes(64), t, i)
        w.finish()


def _percentiles_us(lateness_us) -> dict:
    a = np.asarray(lateness_us, dtype=float)
    return {"lateness_p50_us": float(np.percentile(a, 50)), "lateness_p99_us": float(np.percentile(a, 99)),
            "lateness_max_us": float(a.max())}


def bare_publisher_lateness(session, samples: list, key: str) -> dict:
    """The floor: one Zenoh publisher in a plain sleep-until loop over samples already in memory, lateness
    taken the player's way (after the put, against the sample's due time)."""
    pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
    deadline = time.monotonic() + 2.0
    while not pub.matching_status.matching and time.monotonic() < deadline:
        time.sleep(0.01)
    encodings = {s.encoding: zenoh.Encoding(s.encoding) for s in samples}
    start_ns = samples[0].log_time_ns
    lateness_us = []
    t0 = time.perf_counter()
    for s in samples:
        due = t0 + (s.log_time_ns - start_ns) / 1e9
        now = time.perf_counter()
        if due > now:
            time.sleep(due - now)
        pub.put(s.payload, encoding=encodings[s.encoding], attachment=wrap_replayed(s.attachment))
        lateness_us.append((time.perf_counter() - due) * 1e6)
    pub.undeclare()
    return lateness_us


def replay_lateness(folder: Path, rate_hz: float = 1000.0, seconds: float = 5.0, rounds: int = 1) -> dict:
    """The player replaying a 1 kHz recording into a live session, beside the bare publisher loop on the same
    samples in the same run (alternating, `rounds` times each); ratios of the player's p50/p99 to the bare."""
    path = folder / "lateness.mcap"
    _lateness_file(path, rate_hz, seconds)
    port = free_port()
    pub_session = open_session(BusConfig(listen=(f"tcp/127.0.0.1:{port}",), multicast=False))
    sub_session = open_session(BusConfig(connect=(f"tcp/127.0.0.1:{port}",), listen=(), multicast=False))
    got = Counter()
    sub = sub_session.declare_subscriber("softtwin/bench/**", lambda s: got.update((str(s.key_expr),)))
    time.sleep(0.3)
    timeline = Timeline([path])
    samples = list(timeline.samples())
    player_lat: list[float] = []
    bare_lat: list[float] = []
    bare_runs, player_runs = [], []
    published = 0
    for _ in range(rounds):
        one = bare_publisher_lateness(pub_session, samples, "softtwin/bench/lateness-bare")
        bare_runs.append(_percentiles_us(one))
        bare_lat.extend(one)
        time.sleep(0.2)
        player = Player(pub_session, timeline, ReplayConfig())
        player.run()
        player_runs.append(player.lateness_summary())
        player_lat.extend(player.lateness_us)
        published += player.published
        player.close()
        time.sleep(0.2)
    time.sleep(0.2)
    sub.undeclare()
    timeline.close()
    sub_session.close()
    pub_session.close()
    bare = _percentiles_us(bare_lat)
    lat = _percentiles_us(player_lat)
    return {**lat, "published": published, "received": got["softtwin/bench/lateness"], "rate_hz": rate_hz,
            "bare_publisher": {**bare, "published": len(bare_lat), "received": got["softtwin/bench/lateness-bare"]},
            "rounds": {"player": player_runs, "bare_publisher": bare_runs},
            "ratio_p50": lat["lateness_p50_us"] / max(bare["lateness_p50_us"], 1e-3),
            "ratio_p99": lat["lateness_p99_us"] / max(bare["lateness_p99_us"], 1e-3)}


def seek_time(folder: Path, size_gb: float) -> dict:
    """Time to the first message after a seek into the middle of a large recording."""
    path = folder / "big.mcap"
    payload_size = 4096
    n = int(size_gb * 1e9 / payload_size)
    rng = np.random.default_rng(0)
    block = rng.bytes(payload_size * 16)
    t0 = time.perf_counter()
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=DEFAULT_CHUNK_SIZE_BYTES, compression=CompressionType.NONE)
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


# per robot: (stream, payload bytes, samples per 100 Hz tick); about the sizes the pipeline publishes
MIXED_STREAMS = (("sensors/raw", 420, 1), ("truth/markers", 300, 1), ("truth/armature", 520, 1),
                 ("markers", 300, 1), ("spline", 2600, 1), ("armature", 520, 1), ("mesh", 24_064, 0.1))


def mixed_publisher(connect: str, robots: int, rate_hz: float, seconds: float) -> dict:
    """The recorded streams of `robots` robots at `rate_hz` (mesh at a tenth; 0: as fast as BLOCK allows).
    Run in its own process: `python -m softtwin_bench.record CONNECT ROBOTS RATE_HZ SECONDS`."""
    session = open_session(BusConfig(connect=(connect,), listen=(), multicast=False))
    rng = np.random.default_rng(7)
    pubs = []
    for r in range(robots):
        for name, size, every in MIXED_STREAMS:
            enc = f"application/cdr;{keys.stream(name).type_name}"
            pub = session.declare_publisher(keys.data_key(f"r{r}", name), encoding=zenoh.Encoding(enc),
                                            congestion_control=zenoh.CongestionControl.BLOCK)
            pubs.append((pub, rng.bytes(size), round(1 / every)))
    deadline = time.monotonic() + 10
    while not all(p.matching_status.matching for p, _, _ in pubs) and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.2)
    period = 1.0 / rate_hz if rate_hz > 0 else 0.0
    sent, tick = 0, 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for pub, body, step in pubs:
            if tick % step == 0:
                pub.put(body, attachment=seq_attachment(tick // step))
                sent += 1
        tick += 1
        if period:
            due = t0 + tick * period
            while (now := time.perf_counter()) < due:
                time.sleep(max(0.0, due - now - 0.0002))
    elapsed = time.perf_counter() - t0
    session.close()
    return {"sent": sent, "elapsed_s": elapsed}


def _start_publisher(connect: str, robots: int, rate_hz: float, seconds: float) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "softtwin_bench.record", connect, str(robots), str(rate_hz),
                             str(seconds)], stdout=subprocess.PIPE, text=True)


def _proc_cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _rss_bytes(pid: int, field: str = "VmRSS") -> int:
    """RSS from /proc; `RssAnon` leaves out mapped files and the shared memory Zenoh maps per publisher."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) * 1024
    return 0


def recorder_cpu_mixed(folder: Path, robots: int = 10, rate_hz: float = 100.0, seconds: float = 20.0,
                       warmup_s: float = 5.0, env: dict | None = None) -> dict:
    """CPU seconds per 100 k messages of a `softtwin record` process fed the mixed load (every thread:
    receive callbacks, writer, status), from /proc over a window of the publisher's steady rate."""
    port = free_port()
    rec = subprocess.Popen([sys.executable, "-m", "softtwin", "record", "softtwin/**", "-o", str(folder / "mixed.mcap"),
                            "--quiet", "--no-multicast", "--listen", f"tcp/127.0.0.1:{port}"],
                           env=env or dict(os.environ), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(1.0)
    pub = _start_publisher(f"tcp/127.0.0.1:{port}", robots, rate_hz, warmup_s + seconds + 1)
    time.sleep(warmup_s)
    t1, cpu1 = time.monotonic(), _proc_cpu_s(rec.pid)
    time.sleep(seconds)
    t2, cpu2, rss = time.monotonic(), _proc_cpu_s(rec.pid), _rss_bytes(rec.pid)
    sent = json.loads(pub.communicate(timeout=60)[0].strip().splitlines()[-1])
    rec.terminate()
    out, err = rec.communicate(timeout=60)
    if not out.strip():
        raise RuntimeError(f"softtwin record printed no summary: {err[-2000:]}")
    final = json.loads(out.strip().splitlines()[-1])
    msgs = sent["sent"] / sent["elapsed_s"] * (t2 - t1)
    return {"robots": robots, "rate_hz": rate_hz, "window_s": t2 - t1, "msg_per_s": msgs / (t2 - t1),
            "cpu_cores": (cpu2 - cpu1) / (t2 - t1), "cpu_s_per_100k": (cpu2 - cpu1) / msgs * 1e5,
            "sent": sent["sent"], "received": final.get("received"), "written": final.get("written"),
            "dropped": final.get("dropped"), "rss_mb": rss / 1e6}


def recorder_memory_blocked(folder: Path, queue_max_messages: int = 200_000, robots: int = 10,
                            publishers: int = 1, rate_hz: float = 0.0, timeout_s: float = 120.0) -> dict:
    """RSS of a Recorder whose writer is blocked, fed the mixed load (by `publishers` processes of `robots`
    robots each, at `rate_hz` or full rate) until its queue is full: what the queue costs beyond its payload.
    Many slow links are the soak's case: few samples per Zenoh receive batch."""
    port = free_port()
    session = open_session(BusConfig(listen=(f"tcp/127.0.0.1:{port}",), multicast=False))
    cfg = RecorderConfig(writer=WriterConfig(output=folder / "blocked.mcap", fsync=False),
                         keyexprs=("softtwin/**",), queue_max_messages=queue_max_messages,
                         query_latched_timeout_s=0.05)
    rec = Recorder(session, cfg, SchemaRegistry.default())
    release = threading.Event()
    write_batch = rec._writer.write_batch

    def blocked_write(batch, payload_bytes) -> None:
        release.wait()
        write_batch(batch, payload_bytes)

    rec._writer.write_batch = blocked_write
    time.sleep(0.2)
    rss0, anon0 = _rss_bytes(os.getpid()), _rss_bytes(os.getpid(), "RssAnon")
    pubs = [_start_publisher(f"tcp/127.0.0.1:{port}", robots, rate_hz, timeout_s) for _ in range(publishers)]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        st = rec.status()
        if st["dropped"] > 0 or st["queue_depth"] >= queue_max_messages:
            break
        time.sleep(0.2)
    time.sleep(0.5)
    st = rec.status()
    rss, anon = _rss_bytes(os.getpid()), _rss_bytes(os.getpid(), "RssAnon")
    with rec._lock:
        payload = sum(len(entry[2]) for entry in rec._queue)
    for pub in pubs:
        pub.terminate()
        pub.wait(timeout=10)
    release.set()
    rec.stop()
    session.close()
    depth = max(st["queue_depth"], 1)
    return {"queue_depth": st["queue_depth"], "queued_payload_mb": payload / 1e6,
            "queue_bytes_counted_mb": st["queue_bytes"] / 1e6, "rss_growth_mb": (rss - rss0) / 1e6,
            "rss_mb": rss / 1e6, "anon_growth_mb": (anon - anon0) / 1e6,
            "anon_per_entry_b": (anon - anon0 - payload) / depth,
            "dropped_queue_full": st["dropped"]}


#: the parts of `softtwin bench record`, in the order they run
PARTS = ("throughput", "mixed", "memory", "replay", "seek")


def throughput_case(folder: Path, count: int, size: int, compression: str, fsync: bool) -> dict:
    """One case: the bare mcap writer, the bare Zenoh subscriber and the recorder on the same work, back to
    back, with the load average before and after; ratios of the recorder to each."""
    load_start = os.getloadavg()
    bare = bare_mcap(folder / "bare.mcap", count, size, compression)
    (folder / "bare.mcap").unlink()
    floor = bare_zenoh_subscriber(count, size)
    rec = recorder_over_zenoh(folder, count, size, compression, fsync)
    for path in folder.glob("bench-*.mcap"):
        path.unlink()
    return {"bare_mcap": bare, "bare_zenoh": floor, "recorder": rec,
            "ratio": rec["msg_per_s"] / bare["msg_per_s"], "ratio_to_zenoh": rec["msg_per_s"] / floor["msg_per_s"],
            "load_start": list(load_start), "load_end": list(os.getloadavg())}


def run_record_bench(small_count: int = 300_000, big_count: int = 400, seek_gb: float = 1.0,
                     folder: Path | None = None, progress=print, parts: tuple[str, ...] = PARTS) -> dict:
    with tempfile.TemporaryDirectory(dir=folder) as tmp:
        tmp = Path(tmp)
        results: dict = {}
        if "throughput" in parts:
            progress("disk: sequential writes with fsync once a second ...")
            results["disk_fsync"] = disk_write_fsync(tmp / "disk.bin", big_count << 20)
            for label, count, size, comp, fsync in (("64B zstd", small_count, 64, "zstd", True),
                                                    ("1MiB zstd", big_count, 1 << 20, "zstd", True),
                                                    ("1MiB none", big_count, 1 << 20, "none", True),
                                                    ("1MiB zstd no-fsync", big_count, 1 << 20, "zstd", False)):
                progress(f"record {label}: bare mcap writer, bare Zenoh subscriber, recorder over Zenoh ...")
                results[label] = throughput_case(tmp, count, size, comp, fsync)
        if "mixed" in parts:
            progress("recorder CPU per message at the mixed load of 10 robots at 100 Hz ...")
            results["mixed_cpu"] = recorder_cpu_mixed(tmp)
        if "memory" in parts:
            progress("recorder memory with its writer blocked, fed until its queue is full ...")
            results["blocked_memory"] = recorder_memory_blocked(tmp)
        if "replay" in parts:
            progress("replay lateness at 1 kHz ...")
            results["replay_1khz"] = replay_lateness(tmp)
        if "seek" in parts:
            progress(f"seek into the middle of a {seek_gb:g} GB recording ...")
            results["seek"] = seek_time(tmp, seek_gb)
    return results


if __name__ == "__main__":
    print(json.dumps(mixed_publisher(sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4]))))
