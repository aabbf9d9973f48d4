"""`softtwin bench soak`: the whole system for a long time, looking for drops and memory growth.

Per robot either one `softtwin run` process (layout `robot`: source and every stage in one process,
Zenoh delivering between them locally) or four (layout `stage`: `softtwin stage
source|ffnn|shape|skin`, each hop a network transfer); one `softtwin record` with time splits, one
`softtwin gateway` to a mosquitto started here, and an MQTT subscriber in this process counting
what arrives (no JSON parse per pose). Every process listens on its own loopback port (no
multicast); each stage connects to its upstream, and every process connects to the recorder (peers
do not forward for each other), the one publishing the armature also to the gateway. The RSS and
CPU time of every process are sampled from /proc.

At the end, in order: sources stopped, then the stages, gateway and recorder (each prints its
counters), then the session is checked: every split file through the reference `mcap` reader
and `softtwin info`, and the manifest replayed as one `Timeline` (count, monotonic log times,
per-key sequence gaps).
"""

from __future__ import annotations

import os
import platform as _platform
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

from softtwin import keys
from softtwin.errors import ConfigError
from softtwin.ids import validate_robot_id
from softtwin.mcapio.records import RecordingError
from softtwin.pipeline.model_setup import ensure_model
from softtwin.profiles import load_profile
from softtwin_bench.bare_soak import bare_ratios, run_bare_soak, soak_payloads
from softtwin_bench.pipeline import profile_arg
from softtwin_bench.procs import (
    BenchError,
    Broker,
    Gateway,
    StageProcs,
    Subscriber,
    child_env,
    collect_summary,
    endpoint,
    interrupt,
    latency_percentiles_ms,
    listen_ports,
)
from softtwin_bench.soak_checks import (
    TARGETS,
    cpu_by_kind,
    drop_report,
    format_soak,
    per_robot_run_summaries,
    read_split_file,
    replay_as_one,
    rss_growth,
    rss_max_by_period,
    softtwin_info,
    split_run_summaries,
)

LAYERS = ("source", "ffnn", "shape", "skin")
LAYOUTS = ("robot", "stage")
__all__ = ["LAYOUTS", "TARGETS", "SoakConfig", "available_mib", "cpu_by_kind", "format_soak", "rss_kib", "run_soak"]


@dataclass(frozen=True)
class SoakConfig:
    """What runs and for how long; memory windows default to 5 min (shorter runs: a third of the run).

    The first memory window starts after the first split has closed (plus a minute) unless `warmup_s`
    says otherwise: the MCAP writer's summary of an open file (a ChunkIndex per chunk, with the
    message-index offsets of every channel) grows until the file is closed, so the recorder's RSS rises
    through each split and falls when it closes (`max_by_split_mib` shows it per split period)."""

    minutes: float = 30.0
    robots: int = 10
    rate_hz: float = 100.0
    split_minutes: float = 5.0
    rss_period_s: float = 10.0
    warmup_s: float | None = None
    window_s: float = 300.0
    mesh_vertices: int = 2000
    mesh_rate_hz: float = 10.0
    profile: str = "bellows-finger"
    startup_timeout_s: float = 180.0
    min_available_mib: float = 3072.0
    train_samples: int = 300
    layout: str = "robot"
    robots_per_process: int = 1
    """Layout `robot`: robots served by one `softtwin run --robot A --robot B ...` (one pipeline each)."""
    bare_seconds: float = 60.0
    """After the soak, the same traffic through the bare libraries for this long (0: not run)."""

    def __post_init__(self) -> None:
        if self.layout not in LAYOUTS:
            raise ConfigError(f"layout must be {' or '.join(LAYOUTS)}, got {self.layout!r}")
        if self.robots_per_process < 1 or (self.robots_per_process > 1 and self.layout != "robot"):
            raise ConfigError(f"robots_per_process must be >= 1, and above 1 only with layout robot, got "
                             f"{self.robots_per_process} with {self.layout}")
        for name in ("minutes", "rate_hz", "split_minutes", "rss_period_s", "window_s", "mesh_rate_hz",
                     "startup_timeout_s"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be positive, got {getattr(self, name)}")
        if not 1 <= self.robots <= 50:
            raise ConfigError(f"robots must be 1..50, got {self.robots}")
        if not self.bare_seconds >= 0:
            raise ConfigError(f"bare_seconds must not be negative, got {self.bare_seconds}")
        if self.min_available_mib < 0:
            raise ConfigError(f"min_available_mib must not be negative, got {self.min_available_mib}")
        if self.warmup_s is not None and self.warmup_s < 0:
            raise ConfigError(f"warmup_s must not be negative, got {self.warmup_s}")

    @property
    def effective_warmup_s(self) -> float:
        if self.warmup_s is not None:
            return self.warmup_s
        return min(self.split_minutes * 60.0 + 60.0, self.minutes * 60.0 / 3.0)

    @property
    def effective_window_s(self) -> float:
        return min(self.window_s, max(self.rss_period_s, (self.minutes * 60.0 - self.effective_warmup_s) / 3.0))


class _Layer(StageProcs):
    """`softtwin stage` (or `run`) processes of one layer; stderr to a log file (a 30-min run would fill a pipe)."""

    def __init__(self, logs: Path, command: str = "stage") -> None:
        super().__init__()
        self.logs = logs
        self.command = command
        self.robots_of: dict[str, list[str]] = {}

    def start(self, label: str, args: list[str]) -> None:
        with open(self.logs / f"{label.replace('/', '_')}.log", "w") as err:
            p = subprocess.Popen([sys.executable, "-m", "softtwin", self.command, *args], stdout=subprocess.PIPE,
                                 stderr=err, text=True, env=child_env())
        self.procs.append((label, p))

    def check_alive(self) -> None:
        """As `StageProcs.check_alive`, with the last line of the process's log (its stderr is there)."""
        for label, p in self.procs:
            if p.poll() is not None:
                try:
                    lines = (self.logs / f"{label.replace('/', '_')}.log").read_text().strip().splitlines()
                except OSError:
                    lines = []
                raise RuntimeError(f"stage process {label} exited with {p.returncode}: "
                                   f"{lines[-1][-400:] if lines else ''}")


class _Recorder:
    """`softtwin record` with time splits; its JSON summary (received/written/dropped) on SIGINT."""

    def __init__(self, output: Path, listen: str, split_s: float, logs: Path) -> None:
        cmd = [sys.executable, "-m", "softtwin", "record", "-o", str(output), "--split-duration", f"{split_s:g}",
               "--quiet", "--no-multicast", "--listen", listen]
        with open(logs / "recorder.log", "w") as err:
            self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, text=True, env=child_env())

    def check_alive(self) -> None:
        if self.proc.poll() is not None:
            raise BenchError(f"the recorder exited with {self.proc.returncode}")

    def stop(self) -> dict:
        interrupt(self.proc)
        doc, _err = collect_summary(self.proc, 600)  # a recorder behind drains its queue first
        return doc if doc is not None else {"error": f"exit {self.proc.returncode}, no summary"}


def rss_kib(pid: int) -> int | None:
    """VmRSS of a live process in KiB (None when it is gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def available_mib() -> float:
    """MemAvailable of the machine in MiB (inf when /proc/meminfo cannot be read)."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) / 1024
    except (OSError, ValueError, IndexError):
        pass
    return float("inf")


def _cpu_s(pid: int) -> float:
    """Utime + stime of a process in seconds (NaN when it is gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


def _robot_names(n: int) -> list[str]:
    return [validate_robot_id(f"soak{os.getpid() % 100_000}-r{k:02d}") for k in range(n)]


def _wait_banners(layers: list[_Layer], alive: Callable[[], None], timeout_s: float) -> None:
    """Until every stage of these layers says it serves (its banner in its log): then its subscriber is up."""
    deadline = time.monotonic() + timeout_s
    pending = [(layer, label) for layer in layers for label, _p in layer.procs]
    while pending:
        alive()
        if time.monotonic() > deadline:
            raise BenchError(f"{', '.join(label for _l, label in pending[:5])} not serving within {timeout_s:.0f} s")
        pending = [(layer, label) for layer, label in pending
                   if "Ctrl-C to stop" not in (layer.logs / f"{label.replace('/', '_')}.log").read_text()]
        time.sleep(0.2)


def _wait_port(endpoint: str, alive: Callable[[], None], timeout_s: float) -> None:
    host, port = endpoint.split("/", 1)[1].rsplit(":", 1)
    deadline = time.monotonic() + timeout_s
    while True:
        alive()
        with socket.socket() as s:
            if s.connect_ex((host, int(port))) == 0:
                return
        if time.monotonic() > deadline:
            raise BenchError(f"nothing listens on {endpoint} within {timeout_s:.0f} s")
        time.sleep(0.1)


def _start_pipeline(cfg: SoakConfig, model: Path, prof: str, robots: list[str], rec_ep: str, gw_ep: str,
                    logs: Path, alive: Callable[[], None]) -> dict[str, _Layer]:
    """Downstream first; the sources only once every stage serves, so that no stage misses a first sample."""
    layers = {name: _Layer(logs) for name in LAYERS}
    ports = listen_ports(4 * len(robots))
    eps = [[endpoint(p) for p in ports[4 * k:4 * k + 4]] for k in range(len(robots))]
    for k, r in enumerate(robots):
        src, ffnn, shape, skin = eps[k]
        common = ["--robot", r, "--profile", prof, "--no-multicast", "--connect", rec_ep]
        layers["skin"].start(f"{r}/skin", ["skin", *common, "--mesh-vertices", str(cfg.mesh_vertices),
                                           "--mesh-rate", f"{cfg.mesh_rate_hz:g}", "--listen", skin])
        layers["shape"].start(f"{r}/shape", ["shape", *common, "--listen", shape, "--connect", skin,
                                             "--connect", gw_ep])
        layers["ffnn"].start(f"{r}/ffnn", ["ffnn", *common, "--model", str(model), "--listen", ffnn,
                                           "--connect", shape])

    def all_alive() -> None:
        alive()
        for layer in layers.values():
            layer.check_alive()

    try:
        _wait_banners([layers["skin"], layers["shape"], layers["ffnn"]], all_alive, cfg.startup_timeout_s)
        for k, r in enumerate(robots):
            src, ffnn, _shape, _skin = eps[k]
            layers["source"].start(f"{r}/source", ["source", "--robot", r, "--profile", prof, "--no-multicast",
                                                   "--connect", rec_ep, "--source", "sim", "--rate",
                                                   f"{cfg.rate_hz:g}", "--seed", str(k), "--listen", src,
                                                   "--connect", ffnn])
    except BaseException:  # one stage that does not start: the others of every layer are stopped too
        for layer in layers.values():
            layer.stop()
        raise
    return layers


def run_groups(robots: list[str], per_process: int) -> list[list[str]]:
    """The robots of each `softtwin run` process, in order."""
    return [robots[k:k + per_process] for k in range(0, len(robots), per_process)]


def _start_runs(cfg: SoakConfig, model: Path, prof: str, robots: list[str], rec_ep: str, gw_ep: str,
                logs: Path, alive: Callable[[], None]) -> dict[str, _Layer]:
    """`softtwin run` processes of `robots_per_process` robots each (robot k with seed k); a source
    starts once the stages of its process are declared, so no stage misses a first sample. Only
    ffnn, shape and skin run (`--stages`): no camera, so no footage stage."""
    layer = _Layer(logs, command="run")
    groups = run_groups(robots, cfg.robots_per_process)
    ports = listen_ports(len(groups))
    try:
        first = 0
        for k, group in enumerate(groups):
            label = f"{group[0]}/run" if len(group) == 1 else f"{group[0]}+{len(group) - 1}/run"
            layer.start(label, [arg for r in group for arg in ("--robot", r)]
                        + ["--profile", prof, "--no-multicast", "--source", "sim", "--seed", str(first),
                           "--rate", f"{cfg.rate_hz:g}", "--camera-fps", "0", "--stages", "ffnn,shape,skin",
                           "--model", str(model), "--mesh-vertices", str(cfg.mesh_vertices),
                           "--mesh-rate", f"{cfg.mesh_rate_hz:g}", "--listen", endpoint(ports[k]),
                           "--connect", rec_ep, "--connect", gw_ep])
            layer.robots_of[label] = group
            first += len(group)

        def all_alive() -> None:
            alive()
            layer.check_alive()

        _wait_banners([layer], all_alive, cfg.startup_timeout_s)
    except BaseException:  # one that does not start: the others are stopped too
        layer.stop()
        raise
    return {"run": layer}


class _Sampler:
    """RSS of every process every `period_s`, and what the MQTT subscriber got per robot."""

    def __init__(self, pids: dict[str, int], sub: Subscriber, period_s: float) -> None:  # sub: counting
        self.pids = pids
        self.sub = sub
        self.period_s = period_s
        self.t_s: list[float] = []
        self.rss: dict[str, list[int]] = {k: [] for k in pids}
        self.cpu: dict[str, list[float]] = {k: [] for k in pids}
        self.mqtt: dict[str, int] = {}
        self.loads: list[float] = []
        self.t0 = time.monotonic()

    def drain_mqtt(self) -> None:
        for robot, n in self.sub.take_counts().items():
            self.mqtt[robot] = self.mqtt.get(robot, 0) + n

    def sample(self) -> None:
        self.drain_mqtt()
        self.t_s.append(time.monotonic() - self.t0)
        for label, pid in self.pids.items():
            v = rss_kib(pid)
            self.rss[label].append(v if v is not None else 0)
            self.cpu[label].append(_cpu_s(pid))
        self.loads.append(os.getloadavg()[0])


def _wait_online(sub: Subscriber, robots: list[str], alive: Callable[[], None], timeout_s: float) -> None:
    """Until the gateway's MQTT link of every robot is up (its retained status online), before any pose."""
    deadline = time.monotonic() + timeout_s
    while any(sub.online_since(r, 0) is None for r in robots):
        alive()
        if time.monotonic() > deadline:
            raise BenchError(f"the gateway's MQTT links not online within {timeout_s:.0f} s")
        time.sleep(0.1)


def _wait_flowing(sampler: "_Sampler", robots: list[str], alive: Callable[[], None], timeout_s: float) -> float:
    """Until every robot's armature reaches MQTT (source -> ffnn -> shape -> gateway -> broker); counted."""
    t0 = time.monotonic()
    while any(sampler.mqtt.get(r, 0) == 0 for r in robots):
        alive()
        if time.monotonic() - t0 > timeout_s:
            missing = sorted(r for r in robots if sampler.mqtt.get(r, 0) == 0)
            raise BenchError(f"no pose over MQTT from {', '.join(missing)} within {timeout_s:.0f} s")
        sampler.drain_mqtt()
        time.sleep(0.2)
    return time.monotonic() - t0


def _stop_all(layers: dict[str, _Layer], gw: Gateway | None, rec: _Recorder | None) -> dict:
    """Upstream first, so that every message a stage got has reached the recorder before it stops.

    The `run` layer's processes stop their source first and drain their stages themselves; their
    summaries are split per stage (`split_run_summaries`), so both layouts are judged alike."""
    out: dict = {name: {} for name in LAYERS}
    for name, layer in layers.items():
        if name == "run":
            out.update(split_run_summaries(per_robot_run_summaries(layer.stop(whole=True), layer.robots_of)))
        else:
            out[name] = layer.stop()
        time.sleep(1.0)
    out["gateway"] = gw.stop() if gw is not None else {}
    out["recorder"] = rec.stop() if rec is not None else {}
    return out


def run_soak(cfg: SoakConfig, model: Path | None = None, keep: Path | None = None,
             say: Callable[[str], None] = lambda _m: None) -> dict:
    """The run of the module docstring; returns every figure (see `format_soak`)."""
    prof = load_profile(cfg.profile)
    robots = _robot_names(cfg.robots)
    with tempfile.TemporaryDirectory(prefix="softtwin-bench-soak-") as tmp:
        work = Path(keep) if keep is not None else Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        logs = work / "logs"
        logs.mkdir(exist_ok=True)
        if model is None:
            say(f"training a model on {cfg.train_samples} virtual-actuator samples ...")
            model, _ = ensure_model(prof, work / "soak.onnx", n=cfg.train_samples, say=lambda _m: None)
        result: dict = {"config": asdict(cfg), "targets": dict(TARGETS),
                        "machine": {"cpus": os.cpu_count(), "python": _platform.python_version(),
                                    "load_avg_1min_at_start": os.getloadavg()[0]}}
        broker = Broker(work)
        broker.start()
        rec_ep, gw_ep = (endpoint(p) for p in listen_ports(2))
        output = work / "soak.mcap"
        layers: dict[str, _Layer] = {}
        gw = rec = sub = sampler = None
        leftover: dict[str, int] = {}
        try:
            rec = _Recorder(output, rec_ep, cfg.split_minutes * 60.0, logs)
            gw = Gateway(broker.port, gw_ep, [], robots=tuple(robots))
            sub = Subscriber(broker.port, counting=True)
            _wait_online(sub, robots, gw.check_alive, cfg.startup_timeout_s)
            _wait_port(rec_ep, rec.check_alive, cfg.startup_timeout_s)
            _wait_port(gw_ep, gw.check_alive, cfg.startup_timeout_s)
            per = {"robot": "one softtwin run process", "stage": "4 stage processes"}[cfg.layout]
            per = (per if cfg.robots_per_process == 1
                   else f"one softtwin run process per {cfg.robots_per_process} robots")
            say(f"starting {per} per robot for {cfg.robots} robots at {cfg.rate_hz:g} Hz ...".replace(
                "robots per robot", "robots"))

            def alive() -> None:
                for layer in layers.values():
                    layer.check_alive()
                gw.check_alive()
                rec.check_alive()

            start = _start_runs if cfg.layout == "robot" else _start_pipeline
            layers = start(cfg, Path(model), profile_arg(prof), robots, rec_ep, gw_ep, logs, alive)

            pids = {label: p.pid for layer in layers.values() for label, p in layer.procs}
            pids.update(recorder=rec.proc.pid, gateway=gw.proc.pid, mosquitto=broker.proc.pid, bench=os.getpid())
            sampler = _Sampler(pids, sub, cfg.rss_period_s)
            t_sources = time.monotonic()
            result["startup_s"] = _wait_flowing(sampler, robots, alive, cfg.startup_timeout_s)
            sampler.t0 = time.monotonic()
            total_s = cfg.minutes * 60.0
            say(f"flowing after {result['startup_s']:.1f} s; soak for {cfg.minutes:g} min, RSS of {len(pids)} "
                f"processes every {cfg.rss_period_s:g} s, splits every {cfg.split_minutes:g} min ...")
            next_t = sampler.t0
            while True:
                now = time.monotonic()
                if now >= next_t:
                    sampler.sample()
                    alive()
                    next_t += cfg.rss_period_s
                    if len(sampler.t_s) % max(1, round(60 / cfg.rss_period_s)) == 0:
                        say(f"  {sampler.t_s[-1]:.0f} s: MQTT {sum(sampler.mqtt.values())} poses, load "
                            f"{sampler.loads[-1]:.1f}, recorder RSS {sampler.rss['recorder'][-1] / 1024:.0f} MiB")
                if available_mib() < cfg.min_available_mib:  # a recorder far behind would take the machine down
                    result["stopped_early"] = (f"after {now - sampler.t0:.0f} s: the machine's available memory "
                                               f"fell below {cfg.min_available_mib:.0f} MiB")
                    say(f"stopping early: {result['stopped_early']}")
                    break
                if now - sampler.t0 >= total_s:
                    break
                time.sleep(min(0.5, max(0.0, next_t - now)))
            sampler.sample()
            result["sources_s"] = time.monotonic() - t_sources
            say("stopping (sources first) ...")
        finally:
            summaries = _stop_all(layers, gw, rec)
            time.sleep(0.5)
            if sub is not None:
                sub.close()
                leftover = sub.take_counts()
                result["mqtt_latency"] = {**latency_percentiles_ms(sub.latency_hist), "slow_parsed": sub.slow_parsed,
                                          "unparsed": sub.unparsed, "link_error": sub.error}
            broker.kill()
        for robot, n in leftover.items():
            sampler.mqtt[robot] = sampler.mqtt.get(robot, 0) + n
        result["machine"]["load_avg_1min_at_end"] = os.getloadavg()[0]
        result["machine"]["load_avg_1min_median"] = float(sorted(sampler.loads)[len(sampler.loads) // 2])
        say("checking the session: split files (mcap reader, softtwin info), one timeline ...")
        result.update(_verdicts(cfg, robots, summaries, sampler, output, result["sources_s"],
                                result.get("mqtt_latency", {}).get("unparsed", 0)))
        if cfg.bare_seconds > 0:
            result["bare"] = _bare_reference(cfg, prof, Path(model), robots, work, say)
            result["bare_ratios"] = bare_ratios(result["cpu_cores_by_kind"], result["source_rate_hz"]["median"],
                                                result["bare"])
        result["kept"] = str(work) if keep is not None else None
    return result


def _bare_reference(cfg: SoakConfig, prof, model: Path, robots: list[str], work: Path, say) -> dict:
    """The same traffic through the bare libraries (`softtwin_bench.bare_soak`) on a broker of its own."""
    say(f"the bare reference: the same streams through bare Zenoh, mcap and paho processes for "
        f"{cfg.bare_seconds:g} s ...")
    payloads = soak_payloads(prof.name, model, cfg.mesh_vertices)
    broker = Broker(work)
    broker.start()
    try:
        return run_bare_soak(robots, cfg.rate_hz, cfg.bare_seconds, payloads, broker.port, work, cfg.mesh_rate_hz)
    finally:
        broker.kill()


def _verdicts(cfg: SoakConfig, robots: list[str], summaries: dict, sampler: _Sampler, output: Path,
              sources_s: float, mqtt_unparsed: int) -> dict:
    manifest = output.with_name(output.stem + ".session.json")
    splits = sorted(output.parent.glob(f"{output.stem}-[0-9][0-9][0-9][0-9].mcap"))
    files = []
    for path in splits:
        r = read_split_file(path)
        info = softtwin_info(path)
        r["info_ok"] = "error" not in info and bool(info.get("finalized"))
        r["info_messages"] = info.get("message_count")
        r["readable"] = r["readable"] and r["info_ok"] and r["info_messages"] == r["messages_read"]
        files.append(r)
    session_info = softtwin_info(manifest)
    try:
        timeline = replay_as_one(manifest) if manifest.exists() else {"error": f"no manifest {manifest}"}
    except RecordingError as exc:
        timeline = {"error": str(exc)}
    window = cfg.effective_window_s
    memory = {label: {**rss_growth(sampler.t_s, v, cfg.effective_warmup_s, window),
                      "max_by_split_mib": rss_max_by_period(sampler.t_s, v, cfg.split_minutes * 60.0)}
              for label, v in sampler.rss.items()}
    drops = drop_report(robots, summaries, sampler.mqtt, timeline, session_info, keys.data_key, mqtt_unparsed)
    worst = max(memory.items(), key=lambda kv: kv[1]["growth_pct"] if kv[1]["growth_pct"] == kv[1]["growth_pct"]
                else -1e9)
    per_kind: dict[str, list[float]] = {}
    for label, m in memory.items():
        per_kind.setdefault(label.split("/")[-1], []).append(m["growth_pct"])
    recorded_rates = timeline.get("per_key_rate_hz", {})
    recorded = sorted(recorded_rates.get(keys.data_key(r, "sensors/raw"), 0.0) for r in robots)
    spans = timeline.get("per_key_span_s", {})
    # the sources' own count (the recording lacks what the recorder dropped) over the recorded span of their
    # stream (a `softtwin run` starts its source before the bench knows; the bench's own span is a fallback)
    rates = sorted(max(0, int(summaries.get("source", {}).get(f"{r}/source", {}).get("out") or 0) - 1)
                   / max(spans.get(keys.data_key(r, "sensors/raw"), sources_s), 1e-9) for r in robots)
    return {"cpu_cores_by_kind": cpu_by_kind(sampler.t_s, sampler.cpu),
            "source_rate_hz": {"min": rates[0], "median": rates[len(rates) // 2], "max": rates[-1],
                               "recorded_median": recorded[len(recorded) // 2]},
            "splits": files, "all_splits_readable": bool(files) and all(f["readable"] for f in files),
            "session_info": {k: session_info.get(k) for k in ("message_count", "duration_s", "finalized", "error")},
            "timeline": {k: v for k, v in timeline.items() if not k.startswith("per_key")},
            "drops": drops, "memory": memory, "memory_window_s": window,
            "memory_warmup_s": cfg.effective_warmup_s,
            "memory_worst": {"process": worst[0], **worst[1]},
            "memory_by_kind_max_growth_pct": {k: max(v) for k, v in per_kind.items()},
            "memory_samples": len(sampler.t_s), "stage_summaries": summaries}
