"""`softtwin bench websocket`: the gateway's WebSocketFanout, publish -> browser-side receive.

The fanout runs here; the clients (the `websockets` asyncio client, like a page's WebSocket) run in
another process so they do not share this GIL. Payloads are real armature JSON (the gateway's
encoder, the bellows finger's 7 bones) whose header stamp is the publish time, so a client's
latency is its receive time minus the stamp (one clock, one machine).

Runs: (a) 1 client and (b) 10 clients at the headset rate (60 Hz); (c) one client while the
publisher goes as fast as it can: delivered vs published and the latest-wins replacements, and
whether the client ends on the newest message (no backlog).

Each run is followed by the bare library on the same work (:class:`BareBroadcast`: a plain
``websockets`` server and its ``broadcast``), same payloads, same rate, same client process, so
the ratio ours/bare of p50, p99 and the delivered rate is what the fan-out costs on this machine now.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import subprocess
import sys
import threading
import time

import numpy as np

from softtwin.gateway.coords import unity_local_poses
from softtwin.gateway.formats import armature_json
from softtwin.profiles import load_profile
from softtwin_bench.procs import ratio_or_none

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


class BareBroadcast:
    """The bare library doing the fan-out's work: a ``websockets`` server whose handler only waits for
    the close, and ``broadcast(server.connections, frame)`` per message, the library's documented
    fan-out (no latest-wins, no HTTP files, no JSON check). Its own asyncio loop in its own thread, as
    the fanout's, so the publisher hands each frame over with ``call_soon_threadsafe``."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0) -> None:
        self.host, self.port = host, port
        self._loop: asyncio.AbstractEventLoop | None = None
        self._server = None
        self._stop: asyncio.Event | None = None
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._run, name="bare-websocket", daemon=True)

    def start(self) -> int:
        self._thread.start()
        if not self._ready.wait(10.0) or self._server is None:
            raise RuntimeError("the bare websockets server did not start")
        return self.port

    def publish(self, topic: str, payload: bytes | str) -> None:
        """The same text frame as the fanout's, put together without checking the payload."""
        text = payload.decode() if isinstance(payload, bytes) else payload
        frame = '{"topic":' + json.dumps(topic) + ',"payload":' + text + "}"
        self._loop.call_soon_threadsafe(self._broadcast, frame)

    def _broadcast(self, frame: str) -> None:
        self._broadcast_fn(self._server.connections, frame)

    def _run(self) -> None:
        try:
            asyncio.run(self._serve())
        finally:
            self._ready.set()   # start() reports a server that never came up

    async def _serve(self) -> None:
        # lazy: pulls in websockets
        from websockets.asyncio.server import broadcast, serve

        async def handler(ws) -> None:
            await ws.wait_closed()

        self._broadcast_fn = broadcast
        self._loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        async with serve(handler, self.host, self.port) as server:
            self._server = server
            self.port = list(server.sockets)[0].getsockname()[1]
            self._ready.set()
            await self._stop.wait()

    def close(self) -> None:
        if self._loop is not None and self._stop is not None:
            try:
                self._loop.call_soon_threadsafe(self._stop.set)
            except RuntimeError:
                pass
        self._thread.join(10.0)


def ratios_to_bare(ours: dict, bare: dict) -> dict:
    """Ours as a multiple of the bare library's figure of the same case (None where a side has none):
    latency p50/p99 (above 1: slower) and the delivered rate (below 1: fewer messages through)."""
    return {"p50": ratio_or_none(ours.get("p50_ms"), bare.get("p50_ms")),
            "p99": ratio_or_none(ours.get("p99_ms"), bare.get("p99_ms")),
            "delivered_rate": ratio_or_none(ours.get("delivered_rate_hz"), bare.get("delivered_rate_hz"))}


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
    first, last = result.pop("first_ns", None), result.pop("last_ns", None)
    span_s = (last - first) / 1e9 if first is not None and last is not None else 0.0
    # per client, intervals between first and last receipt: a backlog draining after the publisher stopped counts
    per_client = result.get("received", 0) / clients
    result["delivered_rate_hz"] = (per_client - 1) / span_s if span_s > 0 and per_client > 1 else None
    return result


def run_websocket_bench(seconds: float = 3.0, rate_hz: float = 60.0, many: int = 10, bare: bool = True) -> dict:
    # lazy: pulls in websockets
    from softtwin.gateway.websocket import WebSocketFanout

    names, p, q = _finger_pose()
    results = {"payload_bytes": len(_payload(1, time.time_ns(), names, p, q)), "load_start": list(os.getloadavg())}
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
        if bare:  # right after ours: the same case on the bare library
            r["bare"] = run_bare_case(clients, rate, seconds, names, p, q)
    results["load_end"] = list(os.getloadavg())
    return finish(results)


def run_bare_case(clients: int, rate_hz: float, seconds: float, names, p, q) -> dict:
    """One case on :class:`BareBroadcast`: the same publisher loop and client process as ours."""
    server = BareBroadcast()
    port = server.start()
    try:
        return _run_case(server, f"ws://127.0.0.1:{port}/ws", clients, rate_hz, seconds, names, p, q)
    finally:
        server.close()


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
        b = c.get("bare")
        if b is None:
            continue
        if "error" in b:
            lines.append(f"    bare websockets broadcast: failed {b}")
            continue
        lines.append(f"    bare websockets broadcast: p50 {b['p50_ms']:.3f} ms, p99 {b['p99_ms']:.3f} ms, "
                     f"max {b['max_ms']:.2f} ms; published {b['published']} ({b['publish_rate_hz']:.0f}/s), "
                     f"delivered {_rate(b.get('delivered_rate_hz'))} per client "
                     f"(ours {_rate(c.get('delivered_rate_hz'))}), "
                     f"ended on the newest: {b['all_ended_on_newest']}")
        ratio = c.get("ratio_to_bare") or {}
        lines.append(f"    ours/bare: p50 {_x(ratio.get('p50'))}, p99 {_x(ratio.get('p99'))}, "
                     f"delivered rate {_x(ratio.get('delivered_rate'))}")
    if "load_start" in r:
        lines.append(f"  load average {r['load_start'][0]:.2f} -> {r['load_end'][0]:.2f}")
    return "\n".join(lines)


def _rate(v) -> str:
    return "n/a" if v is None else f"{v:.0f}/s"


def _x(v) -> str:
    return "n/a" if v is None else f"{v:.3g}x"


# -- the client process ----------------------------------------------------------------------------
async def _clients(url: str, n: int) -> dict:
    # lazy: pulls in websockets
    from websockets.asyncio.client import connect

    latencies: list[int] = []
    last_seq: list[int] = [0] * n
    counts = [0] * n
    span = [None, None]   # first and last receipt over all clients (ns)

    async def one(i: int, ws) -> None:
        async for text in ws:
            now = time.time_ns()
            frame = json.loads(text)
            if frame["topic"] == STOP_TOPIC:
                return
            header = frame["payload"]["header"]
            latencies.append(now - (header["stamp"]["secs"] * 1_000_000_000 + header["stamp"]["nsecs"]))
            span[0] = span[0] or now
            span[1] = now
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
            "max_ms": float(lat.max()) if lat.size else float("nan"), "last_seq": last_seq,
            "first_ns": span[0], "last_ns": span[1]}


def _client_main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="python -m softtwin_bench.websocket")
    ap.add_argument("--client", required=True, metavar="URL")
    ap.add_argument("--clients", type=int, default=1)
    args = ap.parse_args(argv)
    r = asyncio.run(_clients(args.client, args.clients))
    print(json.dumps(r), flush=True)
    return 0


def finish(results: dict) -> dict:
    """Mark whether each client's last message was the last one published (no backlog left), for ours
    and the bare case beside it; then the ratios ours/bare."""
    for v in results.values():
        if not isinstance(v, dict):
            continue
        for case in (v, v.get("bare")):
            if isinstance(case, dict) and "last_seq" in case:
                case["all_ended_on_newest"] = all(s == case["published"] for s in case["last_seq"])
                del case["last_seq"]
        if isinstance(v.get("bare"), dict) and "error" not in v and "error" not in v["bare"]:
            v["ratio_to_bare"] = ratios_to_bare(v, v["bare"])
    return results


if __name__ == "__main__":
    sys.exit(_client_main(sys.argv[1:]))
