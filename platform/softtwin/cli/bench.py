"""`softtwin bench ...`: run a benchmark and print its figures (and JSON with --json)."""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

from softtwin.bus.cpu_latency import CpuLatencyError
from softtwin.cli.bus_args import add_cpu_latency_argument, cpu_latency_request_from_args
from softtwin.errors import ConfigError


def _record_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--count", type=int, default=300_000, help="64 B messages per run")
    p.add_argument("--big-count", type=int, default=400, help="1 MiB messages per run")
    p.add_argument("--seek-gb", type=float, default=1.0, help="size of the recording sought into")
    p.add_argument("--parts", default="throughput,mixed,memory,replay,seek,codec", metavar="A,B,...",
                   help="throughput (recorder beside the bare mcap writer and the bare Zenoh subscriber), mixed, "
                        "memory, replay, seek, codec (default all)")
    p.add_argument("--json", action="store_true")


def _replay_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rate", type=float, default=1000.0, help="samples per second (default 1000)")
    p.add_argument("--seconds", type=float, default=5.0, help="length of the recording (default 5)")
    p.add_argument("--rounds", type=int, default=3, help="alternating bare/player runs (default 3)")
    p.add_argument("--json", action="store_true")


def _codec_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true")


def _network_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true")


def _footage_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seconds", type=float, default=2.0, help="duration of each timed loop (default 2)")
    p.add_argument("--rounds", type=int, default=3, help="timed rounds, reported as median and range (default 3)")
    p.add_argument("--json", action="store_true")


def _radius_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seconds", type=float, default=2.0, help="duration of each timed loop (default 2)")
    p.add_argument("--rounds", type=int, default=3, help="timed rounds, reported as median and range (default 3)")
    p.add_argument("--json", action="store_true")


def _session_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seconds", type=float, default=20.0, help="duration of each case (default 20)")
    p.add_argument("--cases", default="none,sim", help="camera cases: none, sim or both (default)")
    p.add_argument("--realtime", type=int, default=None, metavar="PRIO",
                   help="run the sampling thread with SCHED_FIFO at this priority (as softtwin session --realtime)")
    p.add_argument("--json", action="store_true")


def _skinning_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--plot", type=Path, default=Path("skinning.png"), help="where to write the plot")
    p.add_argument("--max-vertices", type=int, default=1_000_000)
    p.add_argument("--json", action="store_true")


def _pipeline_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", type=Path, default=None, help="ONNX model (default: train one into a temp folder)")
    p.add_argument("--e2e-model", type=Path, default=None,
                   help="end-to-end ONNX model (calibrate --end-to-end) for the holistic row "
                   "(default: train one into a temp folder)")
    p.add_argument("--parts", default="steps,in_process,zenoh,robots,fused", metavar="A,B,...",
                   help="which measurements: steps, in_process, zenoh, robots, fused (default all)")
    p.add_argument("--fused-rate", type=float, default=100.0, metavar="HZ",
                   help="sensor rate of the fused chain run (e), the sources' rate (default 100)")
    p.add_argument("--seconds", type=float, default=3.0, help="duration of each Zenoh run (default 3)")
    p.add_argument("--rate", type=float, default=1000.0, metavar="HZ", help="sensor rate of run (c) (default 1000)")
    p.add_argument("--robots", type=int, default=10, help="robots of run (d) (default 10)")
    p.add_argument("--robot-rate", type=float, default=100.0, metavar="HZ", help="rate per robot in (d)")
    p.add_argument("--skin-vertices", type=int, default=100_000)
    p.add_argument("--json", action="store_true")
    add_cpu_latency_argument(p)


def _gateway_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", type=Path, default=None, help="ONNX model (default: train one into a temp folder)")
    p.add_argument("--seconds", type=float, default=5.0, help="duration of the latency run (default 5)")
    p.add_argument("--rate", type=float, default=200.0, metavar="HZ", help="sensor rate of the latency run")
    p.add_argument("--robots", type=int, default=10)
    p.add_argument("--robot-rate", type=float, default=100.0, metavar="HZ")
    p.add_argument("--minutes", type=float, default=1.0, help="duration of the throughput run (default 1)")
    p.add_argument("--rss-period", type=float, default=5.0, metavar="S", help="RSS sampling period (default 5 s)")
    p.add_argument("--parts", default="latency,throughput", metavar="A,B",
                   help="latency (with the bare chain beside it), throughput (with broker restarts); default both")
    p.add_argument("--rounds", type=int, default=3, metavar="N",
                   help="latency: N rounds of ours and the bare chain, the order swapped each round (default 3)")
    p.add_argument("--json", action="store_true")
    add_cpu_latency_argument(p)


def _websocket_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seconds", type=float, default=3.0, help="duration of each run (default 3)")
    p.add_argument("--clients", type=int, default=10, help="clients of the second run (default 10)")
    p.add_argument("--json", action="store_true")


def _view_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--minutes", type=float, default=10.0, help="length of the generated recording (default 10)")
    p.add_argument("--recording", type=Path, default=None,
                   help="convert this recording (generated here first when the file does not exist)")
    p.add_argument("--model", type=Path, default=None, help="ONNX model (default: train one into a temp folder)")
    p.add_argument("--parts", default="convert,live", help="convert, live or both (default)")
    p.add_argument("--phase-seconds", type=float, default=10.0, help="each live phase (default 10)")
    p.add_argument("--rounds", type=int, default=3, help="live phases without/with the viewer (default 3 each)")
    p.add_argument("--rate", type=float, default=120.0, metavar="HZ",
                   help="sensor rate of the live part (default 120: the skin stage then emits every 4th, 30 Hz)")
    p.add_argument("--viewer-sink", choices=("save", "serve"), default="save",
                   help="live part: the viewer writes an .rrd (default) or feeds a served web viewer")
    p.add_argument("--json", action="store_true")


def _router_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seconds", type=float, default=3.0, help="duration of each run (default 3)")
    p.add_argument("--rate", type=float, default=1000.0, metavar="HZ", help="latency run rate (default 1000)")
    p.add_argument("--payload", type=int, default=256, metavar="BYTES", help="latency run payload (default 256)")
    p.add_argument("--json", action="store_true")


def _security_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seconds", type=float, default=3.0, help="duration of each run (default 3)")
    p.add_argument("--rate", type=float, default=1000.0, metavar="HZ", help="latency run rate (default 1000)")
    p.add_argument("--payload", type=int, default=256, metavar="BYTES", help="latency run payload (default 256)")
    p.add_argument("--json", action="store_true")


def _soak_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--minutes", type=float, default=30.0, help="duration of the soak (default 30)")
    p.add_argument("--robots", type=int, default=10, help="robots (default 10)")
    p.add_argument("--rate", type=float, default=100.0, metavar="HZ", help="sensor rate per robot (default 100)")
    p.add_argument("--split-minutes", type=float, default=5.0, help="recorder split duration (default 5)")
    p.add_argument("--rss-period", type=float, default=10.0, metavar="S", help="RSS sampling period (default 10)")
    p.add_argument("--warmup", type=float, default=None, metavar="S",
                   help="start of the first memory window (default: when the first split has closed, plus 60 s; "
                   "at most a third of the run)")
    p.add_argument("--layout", choices=("robot", "stage"), default="robot",
                   help="robot: one `softtwin run` process per robot (default); stage: one `softtwin stage` "
                   "process per stage (source, ffnn, shape, skin) per robot")
    p.add_argument("--robots-per-process", type=int, default=1, metavar="N",
                   help="layout robot: N robots per `softtwin run` process (one pipeline each, default 1)")
    p.add_argument("--bare-seconds", type=float, default=60.0, metavar="S",
                   help="after the soak, the same streams through bare Zenoh, mcap and paho processes for S "
                   "seconds, ours/bare printed (default 60; 0: not run)")
    add_cpu_latency_argument(p)
    p.add_argument("--model", type=Path, default=None, help="ONNX model (default: train one into the work folder)")
    p.add_argument("--keep", type=Path, default=None, metavar="DIR",
                   help="work folder to keep (recording, logs); default a temporary one, removed")
    p.add_argument("--json", action="store_true")


# The handlers import softtwin_bench (and the heavy stages it drives) inside: it loads only for `softtwin bench`.
def _say(message: str) -> None:
    print(message, file=sys.stderr)


def _print(args: argparse.Namespace, results: dict, formatted: Callable[[dict], str] | None = None) -> int:
    """The figures as JSON with --json, else the bench's own text (record/replay/codec: :func:`format_results`)."""
    print(json.dumps(results, indent=2) if args.json else (formatted or format_results)(results))
    return 0


def _run_record(args: argparse.Namespace) -> int:
    # lazy: loaded only when this command runs (CLI start-up stays light)
    from softtwin_bench.codec import run_codec_bench

    # lazy: loaded only when this command runs (CLI start-up stays light)
    from softtwin_bench.record import PARTS, run_record_bench
    parts = tuple(x.strip() for x in args.parts.split(",") if x.strip())
    unknown = set(parts) - {*PARTS, "codec"}
    if unknown or not parts:
        print(f"softtwin: error: --parts takes {', '.join((*PARTS, 'codec'))}; got {args.parts!r}", file=sys.stderr)
        return 2
    results = run_record_bench(args.count, args.big_count, args.seek_gb, progress=_say, parts=parts)
    if "codec" in parts:
        results["codec"] = run_codec_bench()
    return _print(args, results)


def _run_replay(args: argparse.Namespace) -> int:
    # lazy: loaded only when this command runs (CLI start-up stays light)
    from softtwin_bench.record import replay_lateness
    with tempfile.TemporaryDirectory() as tmp:
        results = {"replay_1khz": replay_lateness(Path(tmp), args.rate, args.seconds, args.rounds)}
    return _print(args, results)


def _run_codec(args: argparse.Namespace) -> int:
    # lazy: loaded only when this command runs (CLI start-up stays light)
    from softtwin_bench.codec import format_codec_bench, run_codec_bench
    return _print(args, run_codec_bench(), format_codec_bench)


def _run_network(args: argparse.Namespace) -> int:
    # lazy: loaded only when this command runs (CLI start-up stays light)
    from softtwin_bench.network import format_network_bench, run_network_bench
    return _print(args, run_network_bench(), format_network_bench)


def _run_footage(args: argparse.Namespace) -> int:
    # lazy: pulls in cv2
    from softtwin_bench.footage import format_footage_bench, run_footage_bench
    if not args.seconds > 0 or args.rounds < 1:
        print("softtwin: error: --seconds must be positive and --rounds at least 1", file=sys.stderr)
        return 2
    return _print(args, run_footage_bench(args.seconds, args.rounds), format_footage_bench)


def _run_radius(args: argparse.Namespace) -> int:
    # lazy: pulls in cv2
    from softtwin_bench.curvature import format_radius_bench, run_radius_bench
    if not args.seconds > 0 or args.rounds < 1:
        print("softtwin: error: --seconds must be positive and --rounds at least 1", file=sys.stderr)
        return 2
    return _print(args, run_radius_bench(args.seconds, args.rounds), format_radius_bench)


def _run_session(args: argparse.Namespace) -> int:
    # lazy: loaded only when this command runs (CLI start-up stays light)
    from softtwin_bench.station import format_session_bench, run_session_bench
    cases = tuple(x.strip() for x in args.cases.split(",") if x.strip())
    if not args.seconds > 0 or not cases or any(c not in ("none", "sim") for c in cases):
        print("softtwin: error: --seconds must be positive and --cases a list of none, sim", file=sys.stderr)
        return 2
    results = run_session_bench(args.seconds, cases=cases, realtime_priority=args.realtime, say=_say)
    return _print(args, results, format_session_bench)


def _run_skinning(args: argparse.Namespace) -> int:
    # lazy: loaded only when this command runs (CLI start-up stays light)
    from softtwin_bench.skinning import plot_skinning, run_shape_bench, run_skinning_bench, skinning_table
    counts = tuple(n for n in (10_000, 100_000, 1_000_000) if n <= args.max_vertices)
    results = run_skinning_bench(vertex_counts=counts)
    shape = run_shape_bench()
    plot_skinning(results, args.plot)
    if args.json:
        print(json.dumps({"skinning": results, "shape": shape}, indent=2, default=str))
    else:
        print(skinning_table(results))
        print(f"shape (spline + bones): {json.dumps(shape)}")
        print(f"plot: {args.plot}")
    return 0


def _run_pipeline(args: argparse.Namespace) -> int:
    # lazy: loaded only when this command runs (CLI start-up stays light)
    from softtwin_bench.pipeline import PARTS, format_pipeline_bench, run_pipeline_bench
    if args.e2e_model is not None:
        # lazy: pulls in onnxruntime
        from softtwin.model.outputs import model_outputs_of_file

        outputs = model_outputs_of_file(args.e2e_model) if args.e2e_model.is_file() else None
        if outputs is None or outputs.kind != "pose":
            print(f"softtwin: error: --e2e-model {args.e2e_model}: "
                  + ("not found" if not args.e2e_model.is_file() else
                     "not an end-to-end model (train one with `softtwin calibrate --end-to-end`)"),
                  file=sys.stderr)
            return 2
    parts = tuple(x.strip() for x in args.parts.split(",") if x.strip())
    unknown = set(parts) - set(PARTS)
    if unknown or not parts:
        print(f"softtwin: error: --parts takes {', '.join(PARTS)}; got {args.parts!r}", file=sys.stderr)
        return 2
    results = run_pipeline_bench(args.model, e2e_model=args.e2e_model, seconds=args.seconds, rate_hz=args.rate,
                                 parts=parts, robots=args.robots,
                                 robots_rate_hz=args.robot_rate, robots_seconds=args.seconds,
                                 skin_vertices=args.skin_vertices, fused_rate_hz=args.fused_rate, say=_say)
    return _print(args, results, format_pipeline_bench)


def _run_gateway(args: argparse.Namespace) -> int:
    # lazy: loaded only when this command runs (CLI start-up stays light)
    from softtwin_bench.gateway import BenchError, format_gateway_bench, run_gateway_bench
    try:
        results = run_gateway_bench(args.model, rate_hz=args.rate, seconds=args.seconds, robots=args.robots,
                                    robot_rate_hz=args.robot_rate, minutes=args.minutes,
                                    rss_period_s=args.rss_period, say=_say, rounds=args.rounds,
                                    parts=tuple(x.strip() for x in args.parts.split(",") if x.strip()))
    except (BenchError, ValueError) as exc:
        print(f"softtwin: error: {exc}", file=sys.stderr)
        return 2
    return _print(args, results, format_gateway_bench)


def _run_websocket(args: argparse.Namespace) -> int:
    # lazy: loaded only when this command runs (CLI start-up stays light)
    from softtwin_bench.websocket import format_websocket_bench, run_websocket_bench
    return _print(args, run_websocket_bench(seconds=args.seconds, many=args.clients), format_websocket_bench)


def _run_view(args: argparse.Namespace) -> int:
    # lazy: loaded only when this command runs (CLI start-up stays light)
    from softtwin_bench.view import format_view_bench, run_view_bench
    results = run_view_bench(minutes=args.minutes, recording=args.recording, model=args.model,
                             parts=tuple(x.strip() for x in args.parts.split(",") if x.strip()),
                             phase_s=args.phase_seconds, rounds=args.rounds, rate_hz=args.rate,
                             sink=args.viewer_sink, say=_say)
    return _print(args, results, format_view_bench)


def _run_router(args: argparse.Namespace) -> int:
    # lazy: loaded only when this command runs (CLI start-up stays light)
    from softtwin_bench.router import RouterBenchConfig, format_router_bench, run_router_bench
    try:
        cfg = RouterBenchConfig(seconds=args.seconds, rate_hz=args.rate, payload_bytes=args.payload)
    except ConfigError as exc:
        print(f"softtwin: error: {exc}", file=sys.stderr)
        return 2
    return _print(args, run_router_bench(cfg), format_router_bench)


def _run_security(args: argparse.Namespace) -> int:
    # lazy: pulls in scipy
    from softtwin_bench.security import SecurityBenchConfig, format_security_bench, run_security_bench
    try:
        cfg = SecurityBenchConfig(seconds=args.seconds, rate_hz=args.rate, payload_bytes=args.payload)
    except ConfigError as exc:
        print(f"softtwin: error: {exc}", file=sys.stderr)
        return 2
    try:
        results = run_security_bench(cfg)
    except RuntimeError as exc:
        print(f"softtwin: error: {exc}", file=sys.stderr)
        return 1
    return _print(args, results, format_security_bench)


def _run_soak(args: argparse.Namespace) -> int:
    # lazy: loaded only when this command runs (CLI start-up stays light)
    from softtwin_bench.gateway import BenchError

    # lazy: loaded only when this command runs (CLI start-up stays light)
    from softtwin_bench.soak import SoakConfig, format_soak, run_soak
    try:
        cfg = SoakConfig(minutes=args.minutes, robots=args.robots, rate_hz=args.rate,
                         split_minutes=args.split_minutes, rss_period_s=args.rss_period, warmup_s=args.warmup,
                         layout=args.layout, robots_per_process=args.robots_per_process,
                         bare_seconds=args.bare_seconds)
        results = run_soak(cfg, model=args.model, keep=args.keep, say=_say)
    except (ConfigError, BenchError, RuntimeError) as exc:
        print(f"softtwin: error: {exc}", file=sys.stderr)
        return 2
    return _print(args, results, format_soak)


# the bench verbs: name, its arguments, its run, its help (as cli/main.py's commands)
BENCHES = (
    ("record", _record_arguments, _run_record,
     "recorder throughput vs bare mcap, replay lateness, seek time, codec"),
    ("replay", _replay_arguments, _run_replay,
     "replay lateness at a paced rate beside a bare Zenoh publisher's "
     "sleep-until loop on the same samples, in the same run"),
    ("codec", _codec_arguments, _run_codec,
     "CDR encode/decode against mcap_ros2"),
    ("network", _network_arguments, _run_network,
     "the 16-10-12 network: numpy, ONNX Runtime single sample and batch"),
    ("footage", _footage_arguments, _run_footage,
     "marker extraction frames/s at 640x480 and 1280x720 on one core"),
    ("radius", _radius_arguments, _run_radius,
     "radius of curvature from camera frames: frames/s on 1280x720 on one core, "
     "per-step breakdown"),
    ("session", _session_arguments, _run_session,
     "the softtwin session loop against the emulated station, recorded: "
     "10 Hz sampling and host-stamp jitter (p99 target < 2 ms), without and with the camera, "
     "beside a bare pyserial loop on the same grid"),
    ("skinning", _skinning_arguments, _run_skinning,
     "skinning cost against vertex count and influences (table and plot)"),
    ("pipeline", _pipeline_arguments, _run_pipeline,
     "stage steps, sensor -> armature in one process and over Zenoh "
     "(process per stage, 1 kHz), many robots, the fused chain beside the bare core steps; "
     "beside the paper's figures"),
    ("gateway", _gateway_arguments, _run_gateway,
     "sensor stamp -> MQTT subscriber latency (stages in separate processes), "
     "10 robots x 100 Hz through the gateway with its RSS over time, broker restarts"),
    ("websocket", _websocket_arguments, _run_websocket,
     "the gateway's WebSocket fan-out: publish -> client latency for 1 and "
     "10 clients at 60 Hz, and latest-wins under a flat-out publisher, beside the bare "
     "websockets broadcast"),
    ("view", _view_arguments, _run_view,
     "softtwin view --save of a recording vs real time and vs rerun mcap "
     "convert; pipeline latency with and without a live viewer logging the 100 k mesh at 30 Hz"),
    ("router", _router_arguments, _run_router,
     "the hop through softtwin router: latency at a fixed rate and "
     "throughput flat out (BLOCK), direct peer to peer vs two clients of a router"),
    ("security", _security_arguments, _run_security,
     "through softtwin router: tcp vs tls vs tls + user/password + access "
     "control, latency at a fixed rate and throughput flat out (BLOCK)"),
    ("soak", _soak_arguments, _run_soak,
     "robots x 100 Hz through source -> ffnn -> shape -> skin, recorded with splits, "
     "gateway to MQTT, for minutes: drops, RSS growth of every process, splits readable, "
     "one timeline"),
)
_BENCH_RUNS = {name: run for name, _args, run, _help in BENCHES}


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="bench", metavar="BENCH")
    sub.required = True
    for name, add_bench_arguments, _run, help_text in BENCHES:
        add_bench_arguments(sub.add_parser(name, help=help_text))


def run(args: argparse.Namespace) -> int:
    """The benchmark, with the PM QoS request of --cpu-dma-latency held around it (it acts machine-wide)."""
    try:
        request = cpu_latency_request_from_args(args)
    except CpuLatencyError as exc:
        print(f"softtwin: error: {exc}", file=sys.stderr)
        return 2
    if request is None:
        return _BENCH_RUNS[args.bench](args)
    with request:
        print(f"(/dev/cpu_dma_latency held at {request.limit_us} us during this benchmark: idle CPUs stay warm)",
              file=sys.stderr if getattr(args, "json", False) else sys.stdout)
        return _BENCH_RUNS[args.bench](args)


def format_results(results: dict) -> str:
    lines = []
    for label, r in results.items():
        if isinstance(r, dict) and "bare_mcap" in r:
            b, rec = r["bare_mcap"], r["recorder"]
            lines.append(f"{label:>10}: recorder {rec['msg_per_s']:>10.0f} msg/s {rec['mb_per_s']:>7.1f} MB/s "
                         f"(drops {rec['dropped']}, written {rec['written']}/{rec['sent']}) | bare mcap "
                         f"{b['msg_per_s']:>10.0f} msg/s {b['mb_per_s']:>7.1f} MB/s | ratio {r['ratio']:.2f}")
            if "bare_zenoh" in r:
                z = r["bare_zenoh"]
                lines.append(f"{'':>10}  bare Zenoh subscriber (same publisher, counting callback) "
                             f"{z['msg_per_s']:>10.0f} msg/s {z['mb_per_s']:>7.1f} MB/s | recorder / it "
                             f"{r['ratio_to_zenoh']:.2f} | load {r['load_start'][0]:.2f} -> {r['load_end'][0]:.2f}")
    if "disk_fsync" in results:
        lines.append(f"disk: {results['disk_fsync']['mb_per_s']:.0f} MB/s sequential with fsync once a second")
    if "mixed_cpu" in results:
        r = results["mixed_cpu"]
        lines.append(f"mixed load of {r['robots']} robots x {r['rate_hz']:g} Hz ({r['msg_per_s']:.0f} msg/s): recorder "
                     f"{r['cpu_s_per_100k']:.2f} CPU s per 100 k messages ({r['cpu_cores']:.2f} cores), dropped "
                     f"{r['dropped']}, RSS {r['rss_mb']:.0f} MB")
    if "blocked_memory" in results:
        r = results["blocked_memory"]
        lines.append(f"writer blocked until the queue is full: {r['queue_depth']} queued, payload "
                     f"{r['queued_payload_mb']:.0f} MB, bound counted {r['queue_bytes_counted_mb']:.0f} MB, "
                     "anonymous RSS "
                     f"+{r['anon_growth_mb']:.0f} MB ({r['anon_per_entry_b']:.0f} B per entry beyond the payload), "
                     f"{r['dropped_queue_full']} dropped at the bound")
    if "replay_1khz" in results:
        r = results["replay_1khz"]
        b = r["bare_publisher"]
        lines.append(f"replay {r['rate_hz']:g} Hz: player lateness p50 {r['lateness_p50_us']:.0f} us, p99 "
                     f"{r['lateness_p99_us']:.0f} us, max {r['lateness_max_us']:.0f} us ({r['received']}/"
                     f"{r['published']} received) | bare Zenoh sleep-until publisher "
                     f"p50 {b['lateness_p50_us']:.0f} us, "
                     f"p99 {b['lateness_p99_us']:.0f} us, max {b['lateness_max_us']:.0f} us | ratio p50 "
                     f"{r['ratio_p50']:.2f}, p99 {r['ratio_p99']:.2f}")
    if "seek" in results:
        r = results["seek"]
        lines.append(f"seek: {r['seek_to_first_ms']:.1f} ms to the first message in the middle of a "
                     f"{r['file_gb']:.2f} GB file ({r['messages']} messages, {r['state_keys']} keys re-emitted; "
                     f"open {r['open_s'] * 1e3:.0f} ms)")
    if "codec" in results:
        for name, v in results["codec"].items():
            if name.endswith("_us"):
                lines.append(f"codec {name[:-3]}: {v:.2f} us")
    return "\n".join(lines)
