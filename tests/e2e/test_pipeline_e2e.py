"""The reconstruction pipeline as real processes over real Zenoh on loopback (multicast off, free ports).

One process per stage, fed by the firmware emulator of the serial board with line faults, all of
it recorded; `softtwin demo` end to end with its accuracy against the virtual ground truth; hostile
robot ids refused before they reach a key or a file.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from softtwin.bus.ports import free_port
from st_helpers import run_softtwin, softtwin_cmd

pytestmark = pytest.mark.e2e
ROBOT = "f1"
SENSOR_RATE = 20.0
RUN_S = 6.0


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    """A model trained once for the module on 300 virtual-actuator samples (~6 s here)."""
    from softtwin.pipeline.model_setup import ensure_model
    from softtwin.profiles import load_profile

    path = tmp_path_factory.mktemp("model") / "m.onnx"
    model_path, card = ensure_model(load_profile("bellows-finger"), path, n=300, say=lambda m: None)
    assert model_path.exists() and card, "no model or no model card"
    assert card["errors"]["test"]["marker_rmse_mm_overall"] < 1.0
    return model_path


class Proc:
    """A child process whose stdout and stderr lines are collected by threads as they come."""

    def __init__(self, cmd: list[str], name: str, cwd: Path | None = None) -> None:
        self.name = name
        self.cmd = cmd
        self.out: list[str] = []
        self.err: list[str] = []
        self._cv = threading.Condition()
        self.p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=cwd,
                                  env=dict(os.environ))
        self._threads = [threading.Thread(target=self._pump, args=(self.p.stdout, self.out), daemon=True),
                         threading.Thread(target=self._pump, args=(self.p.stderr, self.err), daemon=True)]
        for t in self._threads:
            t.start()

    def _pump(self, stream, lines: list[str]) -> None:
        for line in stream:
            with self._cv:
                lines.append(line.rstrip("\n"))
                self._cv.notify_all()

    def wait_line(self, which: str, contains: str, timeout: float = 30.0) -> str:
        lines = self.out if which == "out" else self.err
        with self._cv:
            ok = self._cv.wait_for(lambda: any(contains in ln for ln in lines) or self.p.poll() is not None, timeout)
            hit = [ln for ln in lines if contains in ln]
        assert hit, (f"{self.name}: no {contains!r} on std{which} (ok={ok}, rc={self.p.poll()})\n"
                     + "\n".join(self.err[-30:]))
        return hit[0]

    def stop(self, timeout: float = 30.0) -> dict | None:
        """SIGINT, wait, check a clean exit; the last stdout line parsed as JSON (if it is)."""
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGINT)
        try:
            self.p.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.p.kill()
            self.p.wait()
            raise AssertionError(f"{self.name} did not stop on SIGINT within {timeout} s")
        for t in self._threads:
            t.join(timeout=5)
        err = "\n".join(self.err)
        assert self.p.returncode == 0, f"{self.name}: exit {self.p.returncode}\n{err}"
        assert "Traceback" not in err, f"{self.name}:\n{err}"
        try:
            return json.loads(self.out[-1]) if self.out else None
        except json.JSONDecodeError:
            return None

    def kill(self) -> None:
        if self.p.poll() is None:
            self.p.kill()
            self.p.wait()


class Mesh:
    """Bus flags for a full mesh: each process listens on its own port and connects to all earlier ones."""

    def __init__(self) -> None:
        self.endpoints: list[str] = []

    def flags(self) -> list[str]:
        ep = f"tcp/127.0.0.1:{free_port()}"
        flags = ["--no-multicast", "--listen", ep]
        for other in self.endpoints:
            flags += ["--connect", other]
        self.endpoints.append(ep)
        return flags


def read_recording(path: Path) -> dict[str, list]:
    per_topic: dict[str, list] = defaultdict(list)
    with open(path, "rb") as f:
        for schema, channel, message, decoded in make_reader(f, decoder_factories=[DecoderFactory()]) \
                .iter_decoded_messages():
            per_topic[channel.topic].append((message, schema.name, decoded))
    return per_topic


def stamp_ns(decoded) -> int:
    return int(decoded.header.stamp.sec) * 1_000_000_000 + int(decoded.header.stamp.nanosec)


def test_serial_board_one_process_per_stage_all_recorded_faults_counted(tmp_path, model):
    out = tmp_path / "serial.mcap"
    link = tmp_path / "board"
    procs: list[Proc] = []
    try:
        emu = Proc([sys.executable, "-m", "softtwin", "emulate-board", "--link", str(link),
                    "--fault-rate", "0.05"], "emulator")
        procs.append(emu)
        port = emu.wait_line("out", str(link)).strip()
        assert Path(port).is_symlink()

        mesh = Mesh()
        rec = Proc(softtwin_cmd("record", "-o", str(out), *mesh.flags()), "record")
        procs.append(rec)
        rec.wait_line("err", "Ctrl-C to stop")
        stages = {}
        for name, extra in (("skin", ["--mesh-vertices", "2000"]), ("shape", []), ("ffnn", ["--model", str(model)])):
            stages[name] = Proc(softtwin_cmd("stage", name, *extra, *mesh.flags()), name)
            procs.append(stages[name])
            stages[name].wait_line("err", "Ctrl-C to stop")
        time.sleep(1.0)       # the last declarations reach every peer before the first frame
        src = Proc(softtwin_cmd("stage", "source", "--source", f"serial:{port}", "--rate", str(SENSOR_RATE),
                                *mesh.flags()), "source")
        procs.append(src)
        src.wait_line("err", "Ctrl-C to stop")
        time.sleep(RUN_S)

        source = src.stop()["source"]
        time.sleep(1.0)       # let the last frames through the stages
        summaries = {name: stages[name].stop()[name] for name in ("ffnn", "shape", "skin")}
        rec_summary = rec.stop()
        emu.stop()
    finally:
        for p in procs:
            p.kill()

    # the source: faults were counted as drops, frames kept coming
    assert source["dropped"] > 0, source
    assert source["out"] > 0.5 * SENSOR_RATE * RUN_S, source
    assert source["in"] == source["out"] + source["dropped"]
    emu_report = next(ln for ln in emu.err if ln.startswith("answered"))
    assert "faults: none" not in emu_report, emu_report
    # each stage took every frame of the one before it, none lost, none refused
    assert summaries["ffnn"]["in"] == source["out"], (summaries, source)
    assert summaries["ffnn"]["out"] == summaries["ffnn"]["in"]
    assert summaries["shape"]["in"] == summaries["shape"]["out"] == summaries["ffnn"]["out"]
    assert summaries["skin"]["in"] == summaries["shape"]["out"]
    for s in summaries.values():
        assert s["decode_errors"] == 0 and s["step_errors"] == 0, s
    assert rec_summary["dropped"] == 0, rec_summary

    per_topic = read_recording(out)
    key = f"softtwin/{ROBOT}/"
    schemas = {t: {s for _, s, _ in rows} for t, rows in per_topic.items()}
    for stream, type_name in (("sensors/raw", "SensorFrame"), ("markers", "MarkerSet"), ("spline", "Spline"),
                              ("armature", "ArmaturePose"), ("mesh", "MeshVertices")):
        assert per_topic.get(key + stream), f"nothing recorded on {stream}: {sorted(per_topic)}"
        assert schemas[key + stream] == {f"softtwin_msgs/msg/{type_name}"}
    for stage in ("ffnn", "shape", "skin"):
        assert per_topic.get(key + f"diag/{stage}"), f"no diagnostics of {stage} recorded"

    sensors = [stamp_ns(d) for _, _, d in per_topic[key + "sensors/raw"]]
    stamps = {s: {stamp_ns(d) for _, _, d in per_topic[key + s]} for s in ("markers", "spline", "armature", "mesh")}
    assert len(sensors) == source["out"], "the recorder missed sensor frames"
    assert len(set(sensors)) == len(sensors)
    missing = [s for s in sensors if s not in stamps["armature"]]
    assert not missing, f"{len(missing)} of {len(sensors)} sensor frames have no armature"
    assert stamps["markers"] == stamps["spline"] == stamps["armature"] == set(sensors)
    # 20 Hz is under the mesh rate limit (30 Hz): every pose is skinned, unless a loaded machine
    # makes the skin stage fall behind, when latest-wins skips some (never one it did not get)
    assert stamps["mesh"] <= stamps["armature"]
    assert len(stamps["mesh"]) >= 0.9 * len(stamps["armature"])
    n_vertices = {d.vertex_count for _, _, d in per_topic[key + "mesh"]}
    assert len(n_vertices) == 1 and n_vertices.pop() >= 1800
    assert [d.sample_index for _, _, d in per_topic[key + "sensors/raw"]] == list(range(len(sensors)))

    # the faults show as gaps in the sensor stamps, and the pipeline went on after them
    gaps = np.flatnonzero(np.diff(sensors) > 1.8e9 / SENSOR_RATE)
    assert len(gaps) > 0, "no gap where the faults were"
    after_first_fault = sensors[gaps[0] + 1:]
    assert len(after_first_fault) >= 10 and all(s in stamps["armature"] for s in after_first_fault)
    assert max(stamps["mesh"]) > sensors[gaps[-1]]


def test_demo_in_an_empty_folder_accuracy_and_recording(tmp_path, model):
    work = tmp_path / "work"
    work.mkdir()
    out = tmp_path / "demo.mcap"
    result = run_softtwin("demo", "--duration", "6", "--mesh-vertices", "2000", "-o", str(out), "--model", str(model),
                          "--json", "--no-multicast", "--listen", f"tcp/127.0.0.1:{free_port()}", cwd=work, timeout=90)
    assert result.returncode == 0, result.stderr
    assert "Traceback" not in result.stderr, result.stderr
    assert "no model at" not in result.stderr           # the given model was used, nothing trained
    summary = json.loads(result.stdout)
    q = summary["quality"]
    assert q["pairs_markers"] > 200 and q["pairs_bones"] > 200, q
    # a 300-configuration model live on the elastic rod with loads and walls: 0.8-1.4 mm (docs/sim.md)
    assert q["marker_rmse_mm"] < 2.0 and q["bone_rmse_mm"] < 2.0, q
    assert 0 < q["latency_p50_us"] < 50_000, q
    rec = summary["recording"]
    assert rec["dropped"] == 0 and rec["error"] is None and rec["files"] == [str(out)], rec
    assert rec["written"] > 1000
    stages = {s["stage"]: s for s in summary["stages"]}
    assert set(stages) == {"source", "ffnn", "shape", "skin", "footage", "viz"}
    assert stages["source"]["out"] >= 0.8 * 100 * 6, stages["source"]
    assert stages["shape"]["out"] == stages["ffnn"]["out"] > 0
    assert all(s.get("decode_errors", 0) == 0 and s.get("step_errors", 0) == 0 for s in stages.values())
    assert out.exists() and not Path(str(out) + ".active").exists()
    assert sorted(p.name for p in work.iterdir()) == [], "the demo wrote into the working folder"

    info = run_softtwin("info", str(out), "--json")
    assert info.returncode == 0 and "Traceback" not in info.stderr, info.stderr
    data = json.loads(info.stdout)
    channels = {c["topic"]: c for c in data["channels"]}
    k = f"softtwin/{ROBOT}/"
    expected = {"sensors/raw": "softtwin_msgs/msg/SensorFrame", "markers": "softtwin_msgs/msg/MarkerSet",
                "spline": "softtwin_msgs/msg/Spline", "armature": "softtwin_msgs/msg/ArmaturePose",
                "mesh": "softtwin_msgs/msg/MeshVertices", "camera/image": "sensor_msgs/msg/CompressedImage",
                "truth/markers": "softtwin_msgs/msg/MarkerSet", "truth/armature": "softtwin_msgs/msg/ArmaturePose",
                "viz/markers": "visualization_msgs/msg/MarkerArray", "viz/tf": "tf2_msgs/msg/TFMessage"}
    for stream, type_name in expected.items():
        assert k + stream in channels, f"{stream} missing from {sorted(channels)}"
        assert channels[k + stream]["schema_name"] == type_name
        assert channels[k + stream]["count"] > 0
    assert channels[k + "camera/image"]["count"] >= 0.7 * 30 * 6
    assert channels[k + "mesh"]["count"] >= 0.7 * 25 * 6
    assert channels[k + "armature"]["count"] == stages["shape"]["out"]


@pytest.mark.parametrize("robot", ["a/**", "../x"])
@pytest.mark.parametrize("command", [["demo", "--duration", "1"], ["run", "--duration", "1"],
                                     ["stage", "source", "--duration", "1"]])
def test_hostile_robot_ids_are_refused_before_any_key_or_file(tmp_path, robot, command):
    result = run_softtwin(*command, "--robot", robot, "--no-multicast", "--listen",
                          f"tcp/127.0.0.1:{free_port()}", cwd=tmp_path, timeout=60)
    assert result.returncode == 2, (result.stdout, result.stderr)
    assert "Traceback" not in result.stderr
    assert "invalid robot id" in result.stderr and repr(robot) in result.stderr, result.stderr
    assert "[a-z0-9_-]" in result.stderr
    assert list(tmp_path.iterdir()) == [], "a file was created for a refused robot id"
    assert not (tmp_path.parent / "x").exists()


def test_one_run_process_serves_several_robots_each_on_its_own_keys(tmp_path, model):
    """`softtwin run --robot a --robot b`: one pipeline per robot on one session, own seeds, own keys."""
    from softtwin.bus.session import BusConfig, open_session
    from softtwin.msgs import SchemaRegistry

    port = free_port()
    seen: dict[str, list] = defaultdict(list)
    reg = SchemaRegistry.default()
    session = open_session(BusConfig(listen=(f"tcp/127.0.0.1:{port}",), multicast=False))
    sub = session.declare_subscriber("softtwin/*/markers", lambda s: seen[str(s.key_expr)].append(
        reg.decode("softtwin_msgs/msg/MarkerSet", s.payload.to_bytes())["positions"]))
    try:
        r = run_softtwin("run", "--robot", "multi-a", "--robot", "multi-b", "--model", str(model), "--rate", "50",
                         "--duration", "3", "--camera-fps", "0", "--mesh-vertices", "500",
                         "--stages", "ffnn,shape,skin",
                         "--no-multicast",
                         "--connect", f"tcp/127.0.0.1:{port}", "--listen", f"tcp/127.0.0.1:{free_port()}",
                         cwd=tmp_path, timeout=90)
    finally:
        sub.undeclare()
        session.close()
    assert r.returncode == 0, r.stderr[-2000:]
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    assert set(summary) == {"multi-a", "multi-b"}
    for robot, stages in summary.items():
        assert set(stages) == {"source", "ffnn", "shape", "skin"}, "--stages leaves the footage stage out"
        assert stages["source"]["out"] >= 0.6 * 50 * 3, (robot, stages["source"])
        assert stages["ffnn"]["in"] == stages["source"]["out"] and stages["shape"]["in"] == stages["ffnn"]["out"]
        assert stages["ffnn"]["dropped"] == stages["shape"]["dropped"] == 0
    a, b = (np.array(seen[f"softtwin/multi-{x}/markers"]) for x in "ab")
    assert len(a) > 0 and len(b) > 0
    n = min(len(a), len(b))
    assert not np.allclose(a[:n], b[:n]), "the two robots' virtual actuators share a seed"


@pytest.mark.parametrize("flags, message", [
    (["--robot", "dup", "--robot", "dup"], "--robot given twice: dup"),
    (["--robot", "a", "--robot", "b", "--source", "serial:/dev/null"], "several --robot need the sim source"),
    (["--stages", "ffnn,bogus"], "unknown stage(s) bogus"),
    (["--stages", ","], "--stages names no stage"),
])
def test_several_robots_are_refused_where_they_cannot_share_a_process(tmp_path, flags, message):
    r = run_softtwin("run", *flags, "--duration", "1", "--no-multicast", cwd=tmp_path, timeout=60)
    assert r.returncode == 2 and message in r.stderr and "Traceback" not in r.stderr, r.stderr
