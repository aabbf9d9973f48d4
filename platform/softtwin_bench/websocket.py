"""`softtwin bench websocket`: the gateway's WebSocketFanout, publish -> browser-side receive.

The fanout runs here; the clients (the `websockets` asyncio client, like a page's WebSocket) run in
another process so they do not share this GIL. Payloads are real armature JSON (the gateway's
encoder, the bellows finger's 7 bones) whose header stamp is the publish time, so a client's
latency is its receive time minus the stamp (one clock, one machine).

Runs: (a) 1 client and (b) 10 clients at the headset rate (60 Hz); (c) one client while the
publisher goes as fast as it can: delivered vs published and the latest-wins replacements, and
whether the client ends on the newest message (no backlog).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import subprocess
import sys
import time

import numpy as np

from softtwin.gateway.coords import unity_local_poses
from softtwin.gateway.formats import armature_json
from softtwin.profiles import load_profile

STOP_TOPIC = "softtwin/bench/stop"
TOPIC = "softtwin/bench/armature"


def _payload(seq: int, stamp_ns: int, names, p, q) -> bytes:
    return armature_json(seq, stamp_ns, "bench/base", names, p, q)


def _finger_pose():
    # lazy: pulls in scipy
    from softtwin.shape import ArmatureSolver

    profile = load_profile("bellows-finger")
    core = ArmatureSolver(profile)
    free = 0.5 * np.arange(1, len(core.layout.free_names) + 1) / len(core.layout.free_names)
    pos, quat = core.pose_from_free(free)
    p, q = unity_local_poses(pos, quat, profile.parent_indices, relative_to_parent=False)
    return profile.bone_names, p, q


def _start_clients(url: str, n: int) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "softtwin_bench.websocket", "--client", url, "--clients", str(n)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _run_case(fanout, url: str, clients: int, rate_hz: float, seconds: float, names, p, q) -> dict:
    proc = _start_clients(url, clients)
    ready = proc.stdout.readline().strip()
    if ready != "ready":
        raise RuntimeError(f"bench clients did not start: {ready} {proc.stderr.read()}")
    period = 1.0 / rate_hz if rate_hz > 0 else 0.0
    n = 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        n += 1
        fanout.publish(TOPIC, _payload(n, time.time_ns(), names, p, q))
        if period:
            next_t = t0 + n * period
            while (now := time.perf_counter()) < next_t:
                time.sleep(min(next_t - now, 0.002))
    elapsed = time.perf_counter() - t0
    time.sleep(0.5)
    fanout.publish(STOP_TOPIC, "{}")
    out, err = proc.communicate(timeout=60)
    result = json.loads(out.strip().splitlines()[-1]) if out.strip() else {"error": err}
    result.update(published=n, publish_rate_hz=n / elapsed, clients=clients)
    return result


def run_websocket_bench(seconds: float = 3.0, rate_hz: float = 60.0, many: int = 10) -> dict:
    # lazy: pulls in websockets
    from softtwin.gateway.websocket import WebSocketFanout

    names, p, q = _finger_pose()
    results = {"payload_bytes": len(_payload(1, time.time_ns(), names, p, q))}
    for key, clients, rate in (("one_client", 1, rate_hz), ("many_clients", many, rate_hz),
                               ("saturated_one_client", 1, 0.0)):
        fanout = WebSocketFanout("127.0.0.1", 0, None, {})
        port = fanout.start()
        try:
            r = _run_case(fanout, f"ws://127.0.0.1:{port}/ws", clients, rate, seconds, names, p, q)
            r["frames_replaced"] = fanout.stats().frames_replaced
            results[key] = r
        finally:
            fanout.close()
    return finish(results)


def format_websocket_bench(r: dict) -> str:
    lines = [f"websocket fan-out, armature JSON of {r['payload_bytes']} B, clients in another process:"]
    for key in ("one_client", "many_clients", "saturated_one_client"):
        c = r.get(key)
        label = (f"{c.get('clients')} client(s), publisher flat out" if key.startswith("saturated")
                 else f"{c.get('clients')} client(s) at {c.get('publish_rate_hz', 0):.0f} Hz") if c else key
        if c is None or "error" in c:
            lines.append(f"  {label}: failed {c}")
            continue
        lines.append(f"  {label}: publish -> receive p50 {c['p50_ms']:.3f} ms, p99 {c['p99_ms']:.3f} ms, "
                     f"max {c['max_ms']:.2f} ms; published {c['published']} ({c['publish_rate_hz']:.0f}/s), "
                     f"received {c['received']} over all clients, replaced (latest-wins) {c['frames_replaced']}, "
                     f"every client ended on the newest: {c['all_ended_on_newest']}")
    return "\n".join(lines)


# -- the client process ----------------------------------------------------------------------------
async def _clients(url: str, n: int) -> dict:
    # lazy: pulls in websockets
    from websockets.asyncio.client import connect

    latencies: list[int] = []
    last_seq: list[int] = [0] * n
    counts = [0] * n

    async def one(i: int, ws) -> None:
        async for text in ws:
            now = time.time_ns()
            frame = json.loads(text)
            if frame["topic"] == STOP_TOPIC:
                return
            header = frame["payload"]["header"]
            latencies.append(now - (header["stamp"]["secs"] * 1_000_000_000 + header["stamp"]["nsecs"]))
            last_seq[i] = header["seq"]
            counts[i] += 1

    conns = [await connect(url, max_size=2**20) for _ in range(n)]
    print("ready", flush=True)
    await asyncio.gather(*(one(i, ws) for i, ws in enumerate(conns)))
    for ws in conns:
        await ws.close()
    lat = np.array(latencies, dtype=np.float64) / 1e6
    return {"received": int(sum(counts)), "p50_ms": float(np.percentile(lat, 50)) if lat.size else float("nan"),
            "p99_ms": float(np.percentile(lat, 99)) if lat.size else float("nan"),
            "max_ms": float(lat.max()) if lat.size else float("nan"), "last_seq": last_seq}


def _client_main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="python -m softtwin_bench.websocket")
    ap.add_argument("--client", required=True, metavar="URL")
    ap.add_argument("--clients", type=int, default=1)
    args = ap.parse_args(argv)
    r = asyncio.run(_clients(args.client, args.clients))
    print(json.dumps(r), flush=True)
    return 0


def finish(results: dict) -> dict:
    """Mark whether each client's last message was the last one published (no backlog left)."""
    for v in results.values():
        if isinstance(v, dict) and "last_seq" in v:
            v["all_ended_on_newest"] = all(s == v["published"] for s in v["last_seq"])
            del v["last_seq"]
    return results


if __name__ == "__main__":
    sys.exit(_client_main(sys.argv[1:]))
