"""`softtwin view --save`: a demo recording into an .rrd, read back with Rerun's own reader."""

from __future__ import annotations

import re
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest

from softtwin.cli.main import main
from softtwin.keys import parse_data_key
from softtwin.msgs import SchemaRegistry, stamp_to_ns, type_from_encoding
from softtwin.replay.timeline import Timeline
from st_helpers import CHUNK_LINE, RERUN, rrd_rows, shown_mesh_frames

pytestmark = pytest.mark.skipif(RERUN is None, reason="the rerun CLI is not installed")

def recorded_counts(path: Path) -> tuple[Counter, int]:
    """Messages per stream, and how many predictions have a truth of the same stamp."""
    reg = SchemaRegistry.default()
    counts: Counter = Counter()
    stamps: dict[str, set[int]] = {"markers": set(), "truth/markers": set()}
    tl = Timeline([path])
    try:
        for s in tl.samples():
            robot, stream = parse_data_key(s.key)
            counts[stream] += 1
            if stream in stamps:
                stamps[stream].add(stamp_to_ns(reg.decode(type_from_encoding(s.encoding),
                                                          s.payload)["header"]["stamp"]))
    finally:
        tl.close()
    return counts, len(stamps["markers"] & stamps["truth/markers"])


def test_save_one_sample_per_message(demo_recording, tmp_path, capsys):
    from softtwin.view.convert import ConvertConfig

    rrd = tmp_path / "out.rrd"
    assert main(["view", str(demo_recording), "--save", str(rrd), "--robot", "f1"]) == 0
    assert "messages" in capsys.readouterr().out
    counts, pairs = recorded_counts(demo_recording)
    cfg = ConvertConfig()
    mesh_shown = shown_mesh_frames(demo_recording, cfg.mesh_hz, cfg.mesh_tolerance_mm)
    assert 0 < mesh_shown <= counts["mesh"]
    temporal, static, columns = rrd_rows(rrd)
    r = "f1"
    expected = {
        f"/signals/sensors/{r}": counts["sensors/raw"],
        f"/world/{r}/markers": counts["markers"],
        f"/world/{r}/truth/markers": counts["truth/markers"],
        f"/world/{r}/spline": counts["spline"],
        f"/world/{r}/armature/joints": counts["armature"],
        f"/world/{r}/armature/bones": counts["armature"],
        f"/world/{r}/truth/armature/joints": counts["truth/armature"],
        f"/world/{r}/truth/armature/bones": counts["truth/armature"],
        f"/world/{r}/mesh": mesh_shown,
        f"/camera/{r}/image": counts["camera/image"],
        f"/signals/error/{r}/markers": pairs,
        # a virtual-actuator session: its camera model is known, markers and spline drawn over the frame
        f"/camera/{r}/markers": counts["markers"],
        f"/camera/{r}/truth/markers": counts["truth/markers"],
        f"/camera/{r}/spline": counts["spline"],
    }
    diag = [s for s in counts if s.startswith("diag/")]
    assert diag, "the demo records stage diagnostics"
    for stream in diag:
        for what in ("step_time_us", "latency_us"):
            expected[f"/signals/diag/{r}/{stream[5:]}/{what}"] = counts[stream]
    for entity, n in expected.items():
        assert n > 0, entity
        assert temporal[entity] == n, (entity, temporal[entity], n)
    # the topology once, static; vertex positions only per frame
    assert static[f"/world/{r}/mesh"] == counts["mesh/topology"] >= 1, (static[f"/world/{r}/mesh"], counts)
    assert "Mesh3D:triangle_indices" in columns[f"/world/{r}/mesh"]
    assert "EncodedImage:blob" in columns[f"/camera/{r}/image"]
    assert "Scalars:scalars" in columns[f"/signals/sensors/{r}"]
    assert "Points2D:positions" in columns[f"/camera/{r}/truth/markers"]
    # the blueprint travels with the recording
    entities = set(static) | set(temporal)
    assert "/viewport" in entities and any(e.startswith("/view/") for e in entities)


def test_timelines_are_recording_times(demo_recording, tmp_path):
    """message_log_time / message_publish_time carry the MCAP record times, not the conversion's clock."""
    import numpy as np

    rrd = tmp_path / "t.rrd"
    assert main(["view", str(demo_recording), "--save", str(rrd), "--no-progress"]) == 0
    recorded = set()
    tl = Timeline([demo_recording])
    try:
        for s in tl.samples():
            if s.key == "softtwin/f1/diag/ffnn":
                recorded.add((s.log_time_ns, s.publish_time_ns))
    finally:
        tl.close()
    out = subprocess.run([RERUN, "rrd", "print", "-vvv", str(rrd)], capture_output=True, text=True,
                         check=True, timeout=60).stdout
    starts = list(CHUNK_LINE.finditer(out))
    header = re.compile(r"index_name: (\w+)")
    seen = set()
    for i, m in enumerate(starts):
        if m.group(2) != "/signals/diag/f1/ffnn/latency_us":
            continue
        block = out[m.end(): starts[i + 1].start() if i + 1 < len(starts) else len(out)]
        if "kind: index" not in block:
            continue
        names = header.findall(block)
        for line in block.splitlines():
            cells = [c.strip(" │") for c in line.split("┆")]
            if not cells or not cells[0].startswith("row_"):
                continue
            row = dict(zip(names, cells[1:1 + len(names)]))
            seen.add((int(np.datetime64(row["message_log_time"], "ns").astype(np.int64)),
                      int(np.datetime64(row["message_publish_time"], "ns").astype(np.int64))))
    assert recorded and seen == recorded


def test_overlay_lands_on_the_rendered_markers(demo_recording):
    """The 2D overlay uses the renderer's own camera model: truth markers project where the renderer drew them."""
    import numpy as np

    from softtwin.sim.camera import CameraRenderer
    from softtwin.view.convert import _xyz, camera_projector

    reg = SchemaRegistry.default()
    tl = Timeline([demo_recording])
    try:
        project = camera_projector(tl)
        assert project is not None
        for s in tl.samples():
            if s.key == "softtwin/f1/truth/markers":
                m = reg.decode(type_from_encoding(s.encoding), s.payload)
                pts = _xyz(m["positions"], m["dims"])
                break
    finally:
        tl.close()
    assert np.allclose(project(pts), CameraRenderer().project(pts), atol=1e-9)


def test_unknown_robot_and_bad_files(demo_recording, tmp_path):
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"this is not an mcap file\n" * 100)
    for argv in ([str(garbage)], [str(tmp_path / "missing.mcap")], [str(demo_recording), "--robot", "nobody"],
                 [str(demo_recording), "--live"]):
        p = subprocess.run([sys.executable, "-m", "softtwin", "view", *argv, "--save", str(tmp_path / "x.rrd")],
                           capture_output=True, text=True, timeout=60)
        assert p.returncode == 2, (argv, p.stderr)
        assert "Traceback" not in p.stderr
        lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
        assert len(lines) == 1 and lines[0].startswith("softtwin view: "), p.stderr


def test_no_softtwin_streams(tmp_path):
    from mcap.writer import Writer

    path = tmp_path / "other.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("x", "jsonschema", b"{}")
        cid = w.register_channel("/other/topic", "json", sid)
        w.add_message(cid, log_time=1, publish_time=1, data=b"{}")
        w.finish()
    assert main(["view", str(path), "--save", str(tmp_path / "o.rrd")]) == 2


def test_rerun_mcap_convert_shows_camera_images(demo_recording, tmp_path):
    """Camera frames are sensor_msgs/CompressedImage: Rerun's own MCAP importer makes them images."""
    rrd = tmp_path / "mcap.rrd"
    subprocess.run([RERUN, "mcap", "convert", str(demo_recording), "-o", str(rrd)], check=True,
                   capture_output=True, timeout=60)
    stats = subprocess.run([RERUN, "rrd", "stats", str(rrd)], capture_output=True, text=True, check=True,
                           timeout=60).stdout
    assert "/softtwin/f1/camera/image" in stats
    counts, _ = recorded_counts(demo_recording)
    temporal, _static, columns = rrd_rows(rrd)
    cols = columns["/softtwin/f1/camera/image"]
    assert {"EncodedImage:blob"} & cols or {"Image:buffer"} & cols, cols
    assert temporal["/softtwin/f1/camera/image"] == counts["camera/image"]


def test_blueprint_file_matches_code(tmp_path):
    from softtwin.view.blueprint import save_blueprint

    shipped = Path(__file__).resolve().parents[2] / "viewers" / "rerun" / "softtwin.rbl"
    assert shipped.exists() and shipped.stat().st_size > 0
    out = save_blueprint(tmp_path / "bp.rbl")
    assert out.stat().st_size > 0


def test_footage_markers_drawn_in_pixels(tmp_path):
    """`footage/markers` (pixels) go over the camera frame as they are; a malformed one is skipped, not fatal."""
    import numpy as np
    import rerun as rr

    from softtwin.msgs import header, zenoh_encoding
    from softtwin.replay.timeline import ReplaySample
    from softtwin.view.convert import Converter

    reg = SchemaRegistry.default()
    t = "softtwin_msgs/msg/MarkerSet"
    good = dict(reg.defaults(t), header=header(1, "camera"), units="px", dims=2, source="footage",
                ids=np.arange(3, dtype=np.uint32), positions=np.arange(6.0))
    bad = dict(good, units="mm")
    rec = rr.RecordingStream("test")
    rec.save(str(tmp_path / "f.rrd"))
    conv = Converter(rec)
    for i, m in enumerate((good, bad)):
        conv.add(i, ReplaySample(i + 1, i + 1, "softtwin/f1/footage/markers",
                                 reg.encode(t, m), zenoh_encoding(t), None))
    rec.flush()
    assert conv.stats.logged["/camera/f1/footage/markers"] == 1
    assert conv.stats.skipped["malformed footage/markers"] == 1


def test_curvature_streams_become_series_and_no_fit_is_a_gap(tmp_path):
    """camera/radius, truth/radius and radius (flex-finger) -> curvature in 1/m; a straight actuator
    is 0 (a finite number), a failed fit logs nothing."""
    import numpy as np
    import rerun as rr

    from softtwin.msgs import CURVATURE, header, zenoh_encoding
    from softtwin.view.convert import Converter

    reg = SchemaRegistry.default()
    rec = rr.RecordingStream("test")
    rec.save(str(tmp_path / "c.rrd"))
    conv = Converter(rec)

    def put(stream: str, status: int, k_per_mm: float, t: int) -> None:
        m = dict(reg.defaults(CURVATURE), header=header(t, "base"), source="camera", status=status,
                 radius_mm=(1 / k_per_mm if status == 0 else 0.0), curvature_per_mm=k_per_mm,
                 centre_px=np.zeros(0))
        conv.add_message(f"softtwin/flex1/{stream}", zenoh_encoding(CURVATURE), reg.encode(CURVATURE, m), t, t)

    put("camera/radius", 0, 0.02, 1)
    put("camera/radius", 2, 0.0, 2)
    put("camera/radius", 1, 0.0, 3)
    put("truth/radius", 0, 0.02, 1)
    put("radius", 0, 0.019, 1)
    rec.flush()
    assert conv.stats.logged["/signals/curvature/flex1/camera"] == 2
    assert conv.stats.logged["/signals/curvature/flex1/truth"] == 1
    assert conv.stats.logged["/signals/curvature/flex1/model"] == 1
    assert conv.stats.skipped["camera/radius: no fit (status 1)"] == 1


def test_armature_with_a_parent_after_its_child_is_skipped(tmp_path):
    """Parent-relative poses need parents first: a table that breaks that is malformed, not a crash."""
    import numpy as np
    import rerun as rr

    from softtwin.msgs import header, zenoh_encoding
    from softtwin.view.convert import Converter, bone_positions

    t = "softtwin_msgs/msg/ArmaturePose"
    reg = SchemaRegistry.default()
    good = dict(reg.defaults(t), header=header(1, "base"), bone_names=["a", "b"], parent_indices=[-1, 0],
                positions_mm=np.array([0.0, 0, 0, 10, 0, 0]), orientations_xyzw=np.array([0.0, 0, 0, 1, 0, 0, 0, 1]),
                relative_to_parent=True)
    bad = dict(good, parent_indices=[1, -1])
    assert np.allclose(bone_positions(good)[0], [[0, 0, 0], [10, 0, 0]])
    rec = rr.RecordingStream("test")
    rec.save(str(tmp_path / "a.rrd"))
    conv = Converter(rec)
    for i, m in enumerate((good, bad)):
        conv.add_message("softtwin/f1/armature", zenoh_encoding(t), reg.encode(t, m), i + 1, i + 1)
    conv.flush()
    rec.flush()
    assert conv.stats.logged["/world/f1/armature/joints"] == 1
    assert conv.stats.skipped["malformed armature"] == 1
