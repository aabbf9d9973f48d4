"""A publisher process for benchmarks and tests: N samples of S bytes on K keys, as fast as BLOCK allows.

Run as `python -m softtwin_bench.blast --connect ENDPOINT --count N --size S [--rate HZ]`;
prints one JSON line with what it sent.
"""

from __future__ import annotations

import argparse
import json
import random
import struct
import sys
import time

import zenoh

from softtwin.bus.attachment import seq_attachment
from softtwin.bus.session import BusConfig, open_session


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m softtwin_bench.blast")
    p.add_argument("--connect", action="append", default=[])
    p.add_argument("--listen", action="append", default=None)
    p.add_argument("--keys", default="softtwin/bench/blast", help="comma-separated keys, published in turn")
    p.add_argument("--count", type=int, default=100_000, help="samples per key")
    p.add_argument("--size", type=int, default=64)
    p.add_argument("--rate", type=float, default=0.0, help="samples per second per key; 0: as fast as possible")
    p.add_argument("--encoding", default="zenoh/bytes")
    p.add_argument("--wait-match", type=float, default=10.0)
    args = p.parse_args(argv)
    session = open_session(BusConfig(mode="peer", connect=tuple(args.connect),
                                     listen=tuple(args.listen) if args.listen else (), multicast=False))
    keys = args.keys.split(",")
    pubs = [session.declare_publisher(k, encoding=zenoh.Encoding(args.encoding),
                                      congestion_control=zenoh.CongestionControl.BLOCK) for k in keys]
    deadline = time.monotonic() + args.wait_match
    while not all(pub.matching_status.matching for pub in pubs):
        if time.monotonic() > deadline:
            print(json.dumps({"error": "no subscriber matched"}))
            return 1
        time.sleep(0.01)
    time.sleep(0.2)
    body = random.Random(args.size).randbytes(max(0, args.size - 8))
    period = 1.0 / args.rate if args.rate > 0 else 0.0
    t0 = time.perf_counter()
    for i in range(args.count):
        payload = struct.pack("<Q", i) + body if args.size >= 8 else body
        for pub in pubs:
            pub.put(payload, attachment=seq_attachment(i))
        if period:
            due = t0 + (i + 1) * period
            while (now := time.perf_counter()) < due:
                if due - now > 0.0005:
                    time.sleep(due - now - 0.0003)
    elapsed = time.perf_counter() - t0
    time.sleep(0.5)
    session.close()
    print(json.dumps({"sent_per_key": args.count, "keys": keys, "size": args.size, "elapsed_s": elapsed}))
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
