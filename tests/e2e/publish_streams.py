"""Test driver process: typed softtwin streams at a fixed rate, one JSON line of what was sent.

`python publish_streams.py --connect EP --rate 1000 --seconds 10 [--robot f1]`
Publishes SensorFrame, MarkerSet and ArmaturePose on the robot's keys, every
sample carrying the softtwin sequence attachment.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from softtwin import keys
from softtwin.bus.publisher import StreamPublisher
from softtwin.bus.session import BusConfig, open_session
from softtwin.msgs import SchemaRegistry


def messages(i: int, t_ns: int) -> dict[str, dict]:
    header = {"stamp": {"sec": t_ns // 1_000_000_000, "nanosec": t_ns % 1_000_000_000}, "frame_id": "base"}
    return {
        "sensors/raw": {"header": header, "source": "test", "sample_index": i,
                        "channel_names": [f"s{k // 4}.{'rgbc'[k % 4]}" for k in range(16)],
                        "units": ["count"] * 16, "values": np.arange(16, dtype=np.float64) + i},
        "markers": {"header": header, "source": "ffnn", "units": "mm", "dims": 2, "ids": np.arange(6, dtype=np.uint32),
                    "positions": np.linspace(0, 1, 12) * i},
        "armature": {"header": header, "bone_names": ["bone_00", "bone_01"], "parent_indices": [-1, 0],
                     "relative_to_parent": False, "positions_mm": np.zeros(6), "orientations_xyzw": [0, 0, 0, 1] * 2,
                     "parameter_names": ["bone_01.rz_rad"], "parameters": [i * 1e-3],
                     "free_parameter_indices": [0]},
    }


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--connect", action="append", default=[])
    p.add_argument("--robot", default="f1")
    p.add_argument("--rate", type=float, default=1000.0)
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--wait-match", type=float, default=15.0)
    args = p.parse_args()
    registry = SchemaRegistry.default()
    session = open_session(BusConfig(connect=tuple(args.connect), listen=(), multicast=False))
    pubs = {name: StreamPublisher(session, keys.data_key(args.robot, name), keys.stream(name).type_name, registry)
            for name in ("sensors/raw", "markers", "armature")}
    deadline = time.monotonic() + args.wait_match
    while not all(p.matched for p in pubs.values()):
        if time.monotonic() > deadline:
            print(json.dumps({"error": "no subscriber matched"}), flush=True)
            return 1
        time.sleep(0.01)
    time.sleep(0.3)
    n = int(args.rate * args.seconds)
    t0_wall = time.time_ns()
    t0 = time.perf_counter()
    print(json.dumps({"started_ns": t0_wall}), flush=True)
    for i in range(n):
        t_ns = time.time_ns()
        for name, msg in messages(i, t_ns).items():
            pubs[name].put(msg)
        due = t0 + (i + 1) / args.rate
        now = time.perf_counter()
        if due - now > 0.0004:
            time.sleep(due - now - 0.0003)
        while time.perf_counter() < due:
            pass
    elapsed = time.perf_counter() - t0
    time.sleep(0.5)
    print(json.dumps({"sent_per_key": n, "keys": [p.key for p in pubs.values()], "elapsed_s": elapsed,
                      "started_ns": t0_wall, "rate": args.rate}), flush=True)
    session.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
