"""The message-level stage cores (shape, skin) and the StageNode around a core over real Zenoh.

Cores are driven with messages that went through the real codec (`SchemaRegistry.default()`),
their outputs are encoded and decoded back; garbage is rejected and counted, never raised.
The node tests use two Zenoh sessions joined over loopback (the `zenoh_pair` fixture).
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from softtwin import keys, msgs
from softtwin.bus.node import StageNode
from softtwin.bus.publisher import StreamPublisher
from softtwin.profiles import load_profile
from softtwin.rigs import mesh_rig
from softtwin.rigs.bellows import BELLOWS_STAGES
from softtwin.shape.stage import ShapeCore
from softtwin.skin.stage import SkinConfig, SkinCore

REF_JSON = Path(__file__).resolve().parents[1] / "data" / "model" / "ffnn-16-10-12.json"
T0 = 1_700_000_000_000_000_000
ROBOT = "f1"


@pytest.fixture(scope="module")
def profile():
    return load_profile("bellows-finger")


@pytest.fixture(scope="module")
def reg():
    return msgs.SchemaRegistry.default()


@pytest.fixture(scope="module")
def skin(profile):
    return SkinCore(profile, SkinConfig(vertices=2000, max_rate_hz=30.0), mesh_rig(profile, 2000))


def roundtrip(reg, type_name: str, message: dict) -> dict:
    return reg.decode(type_name, reg.encode(type_name, message))


def marker_msg(positions, dims: int = 2, t_ns: int = T0) -> dict:
    pos = np.asarray(positions, dtype=np.float64).ravel()
    n = pos.size // dims if dims else 0
    return {"header": msgs.header(t_ns, "base"), "source": "ffnn", "units": "mm", "dims": dims,
            "ids": np.arange(n, dtype=np.uint32), "positions": pos, "confidence": np.zeros(0, dtype=np.float32)}


def straight(profile) -> np.ndarray:
    return np.c_[np.array(profile.markers.rest_s_mm), np.zeros(profile.markers.count)]


def arc(profile, radius: float, s=None) -> np.ndarray:
    s0 = profile.markers.rest_s_mm[0]
    s = np.array(profile.markers.rest_s_mm) - s0 if s is None else s
    return np.c_[s0 + radius * np.sin(s / radius), radius * (1.0 - np.cos(s / radius))]


def check_encodes(reg, type_name: str, message: dict) -> dict:
    """Encode with the real registry, decode back, every field equal."""
    back = roundtrip(reg, type_name, message)
    for name, value in message.items():
        if isinstance(value, np.ndarray):
            # arrays travel flat (row-major), as the .msg files define them
            np.testing.assert_array_equal(np.asarray(back[name]), value.ravel(), err_msg=f"{type_name}.{name}")
        elif name == "header":
            assert back[name]["stamp"] == msgs.stamp_from_ns(msgs.stamp_to_ns(value["stamp"]))
            assert back[name]["frame_id"] == value["frame_id"]
        else:
            got = back[name]
            assert (list(got) if isinstance(value, (list, tuple)) else got) == (
                list(value) if isinstance(value, (list, tuple)) else value), f"{type_name}.{name}"
    return back


# --- shape ---------------------------------------------------------------------------------------

def test_shape_on_straight_markers_gives_rest_bones_and_a_consistent_spline(profile, reg):
    core = ShapeCore(profile)
    out = core.step(roundtrip(reg, msgs.MARKER_SET, marker_msg(straight(profile), t_ns=T0 + 123)))
    assert set(out) == set(BELLOWS_STAGES["shape"].output_streams) == {"spline", "armature"}
    spline, arm = out["spline"], out["armature"]
    for m in (spline, arm):
        assert msgs.stamp_to_ns(m["header"]["stamp"]) == T0 + 123          # acquisition stamp propagated

    # the spline message: K knots at the marker arc lengths, M samples of points and unit tangents
    k, dims = profile.markers.count, spline["dims"]
    assert dims == 2 and spline["parameterisation"] == "arc_length"
    assert spline["length_mm"] == pytest.approx(85.0)
    np.testing.assert_allclose(spline["knot_s_mm"], np.array(profile.markers.rest_s_mm) - 15.0, atol=1e-9)
    m = len(spline["sample_s_mm"])
    assert m >= 2 and len(spline["knot_s_mm"]) == k
    assert np.asarray(spline["points_mm"]).size == m * dims == np.asarray(spline["tangents"]).size
    assert spline["sample_s_mm"][0] == pytest.approx(0.0) and spline["sample_s_mm"][-1] == pytest.approx(85.0)
    assert np.all(np.diff(spline["sample_s_mm"]) > 0)
    np.testing.assert_allclose(np.asarray(spline["tangents"]).reshape(m, 2), np.tile([1.0, 0.0], (m, 1)), atol=1e-12)
    np.testing.assert_allclose(np.asarray(spline["points_mm"]).reshape(m, 2)[:, 0], 15.0 + spline["sample_s_mm"],
                               atol=1e-9)

    # the armature: bones at their rest arc lengths, identity orientations, a zero free vector
    n = len(profile.bones)
    assert list(arm["bone_names"]) == [b.name for b in profile.bones]
    assert list(arm["parent_indices"]) == [b.parent for b in profile.bones]
    assert arm["relative_to_parent"] is False
    rest = np.array([[b.rest_s_mm, 0.0, 0.0] for b in profile.bones])
    np.testing.assert_allclose(np.asarray(arm["positions_mm"]).reshape(n, 3), rest, atol=1e-9)
    np.testing.assert_allclose(np.asarray(arm["orientations_xyzw"]).reshape(n, 4), np.tile([0, 0, 0, 1.0], (n, 1)),
                               atol=1e-12)
    assert len(arm["parameters"]) == len(arm["parameter_names"])
    free = np.asarray(arm["free_parameter_indices"])
    assert [arm["parameter_names"][i] for i in free] == [f"{b.name}.rz_rad" for b in profile.bones[1:]]
    np.testing.assert_allclose(np.asarray(arm["parameters"])[free], 0.0, atol=1e-12)
    assert core.rejected == 0

    check_encodes(reg, msgs.SPLINE, spline)
    check_encodes(reg, msgs.ARMATURE_POSE, arm)


@pytest.mark.parametrize("radius", [50.0, 120.0])
def test_shape_on_a_constant_curvature_arc_gives_the_exact_bone_angles(profile, reg, radius):
    core = ShapeCore(profile)
    out = core.step(roundtrip(reg, msgs.MARKER_SET, marker_msg(arc(profile, radius))))
    arm = check_encodes(reg, msgs.ARMATURE_POSE, out["armature"])
    check_encodes(reg, msgs.SPLINE, out["spline"])
    n = len(profile.bones)
    s_bones = np.array([b.rest_s_mm for b in profile.bones[1:]]) - 15.0
    exact = s_bones / radius                                    # tangent angle on an arc: s / R
    tol = 0.25 * (17.0 / radius) ** 3 + 1e-9                    # the cubic spline's end-tangent error
    free = np.asarray(arm["parameters"])[np.asarray(arm["free_parameter_indices"])]
    np.testing.assert_allclose(free, exact, atol=tol)
    q = np.asarray(arm["orientations_xyzw"]).reshape(n, 4)
    np.testing.assert_allclose(2 * np.arctan2(q[1:, 2], q[1:, 3]), exact, atol=tol)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    pos = np.asarray(arm["positions_mm"]).reshape(n, 3)
    np.testing.assert_allclose(pos[1:, :2], arc(profile, radius, s_bones), atol=0.05)
    np.testing.assert_allclose(pos[0], 0.0)
    spline = out["spline"]
    assert spline["length_mm"] == pytest.approx(85.0, rel=2e-3)   # the arc is inextensible
    pts = np.asarray(spline["points_mm"]).reshape(-1, 2)
    centre = np.array([15.0, radius])
    np.testing.assert_allclose(np.linalg.norm(pts - centre, axis=1), radius, atol=0.05)


GARBAGE_MARKERS = {
    "3d markers for a 2d profile": lambda p: marker_msg(np.c_[straight(p), np.zeros(6)], dims=3),
    "nan": lambda p: marker_msg(np.where(np.arange(12) == 7, np.nan, straight(p).ravel())),
    "inf": lambda p: marker_msg(np.r_[straight(p).ravel()[:-1], np.inf]),
    "five markers": lambda p: marker_msg(straight(p)[:5]),
    "seven markers": lambda p: marker_msg(np.r_[straight(p), [[110.0, 0.0]]]),
    "odd coordinate count": lambda p: marker_msg(straight(p).ravel()[:11]),
    "empty": lambda p: marker_msg(np.zeros(0)),
    "dims 0": lambda p: marker_msg(straight(p), dims=0),
    "coincident markers": lambda p: marker_msg(np.zeros((6, 2))),
    "two markers on the same point": lambda p: marker_msg(np.r_[straight(p)[:3], straight(p)[2:5]]),
}


@pytest.mark.parametrize("case", list(GARBAGE_MARKERS))
def test_shape_rejects_and_counts_garbage_and_keeps_going(profile, reg, case):
    core = ShapeCore(profile)
    bad = roundtrip(reg, msgs.MARKER_SET, GARBAGE_MARKERS[case](profile))
    assert core.step(bad) is None
    assert core.step(bad) is None
    assert core.rejected == 2
    assert core.step(marker_msg(straight(profile))) is not None      # a good frame after garbage
    assert core.rejected == 2


# --- skin ----------------------------------------------------------------------------------------

def rest_armature(profile, t_ns: int) -> dict:
    n = len(profile.bones)
    return {"header": msgs.header(t_ns, "base"), "bone_names": [b.name for b in profile.bones],
            "parent_indices": [b.parent for b in profile.bones], "relative_to_parent": False,
            "positions_mm": np.array([[b.rest_s_mm, 0.0, 0.0] for b in profile.bones]).ravel(),
            "orientations_xyzw": np.tile([0.0, 0.0, 0.0, 1.0], n), "parameter_names": [],
            "parameters": np.zeros(0), "free_parameter_indices": np.zeros(0, dtype=np.uint32)}


def rotated_armature(profile, t_ns: int, angle: float) -> dict:
    """Every bone rotated rigidly about the base's z axis by `angle`: the mesh must rotate with it."""
    msg = rest_armature(profile, t_ns)
    c, s = np.cos(angle), np.sin(angle)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    n = len(profile.bones)
    msg["positions_mm"] = (np.asarray(msg["positions_mm"]).reshape(n, 3) @ rot.T).ravel()
    msg["orientations_xyzw"] = np.tile([0.0, 0.0, np.sin(angle / 2), np.cos(angle / 2)], n)
    return msg


def test_skin_topology_message_and_rest_and_rigid_poses(profile, reg):
    core = SkinCore(profile, SkinConfig(vertices=2000), mesh_rig(profile, 2000))
    topo = check_encodes(reg, msgs.MESH_TOPOLOGY, core.topology_message(msgs.header(T0, "base")))
    nv = topo["vertex_count"]
    assert nv >= 2000 * 0.9 and topo["mesh_id"] == core.mesh_id
    tri = np.asarray(topo["triangle_indices"])
    rest = np.asarray(topo["rest_positions_mm"]).reshape(-1, 3)
    assert rest.shape == (nv, 3) and tri.size % 3 == 0 and tri.size > 0
    assert tri.min() >= 0 and tri.max() < nv and len(np.unique(tri)) == nv        # every vertex in a face

    out = core.step(roundtrip(reg, msgs.ARMATURE_POSE, rest_armature(profile, T0)))
    mesh = check_encodes(reg, msgs.MESH_VERTICES, out)
    assert mesh["mesh_id"] == topo["mesh_id"] and mesh["vertex_count"] == nv
    assert msgs.stamp_to_ns(mesh["header"]["stamp"]) == T0
    np.testing.assert_allclose(np.asarray(mesh["positions_mm"]).reshape(nv, 3), rest, atol=1e-3)

    angle = 0.3
    out = core.step(roundtrip(reg, msgs.ARMATURE_POSE, rotated_armature(profile, T0 + 10**9, angle)))
    c, s = np.cos(angle), np.sin(angle)
    expected = rest @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]).T
    np.testing.assert_allclose(np.asarray(out["positions_mm"]).reshape(nv, 3), expected, atol=2e-3)
    assert core.rejected == 0 and core.skipped == 0


def test_skin_rate_limit_by_header_stamp_latest_pose_wins(profile):
    core = SkinCore(profile, SkinConfig(vertices=2000, max_rate_hz=30.0), mesh_rig(profile, 2000))   # period 33.3 ms
    ms = 1_000_000
    emitted = []
    for t_ms in (0, 10, 20, 30, 34, 40, 50, 66, 67, 68, 102):
        out = core.step(rotated_armature(profile, T0 + t_ms * ms, angle=t_ms * 1e-3))
        if out is not None:
            emitted.append((t_ms, np.asarray(out["positions_mm"]).copy()))
    # a pose passes once a full period of sensor time has gone by since the last one that passed
    assert [t for t, _ in emitted] == [0, 34, 68, 102]
    assert core.skipped == 7 and core.rejected == 0
    # the mesh is that of the pose that passed (not of an earlier, held-back one)
    ref = SkinCore(profile, SkinConfig(vertices=2000), mesh_rig(profile, 2000))
    for t_ms, verts in emitted:
        want = ref.step(rotated_armature(profile, T0 + t_ms * ms, angle=t_ms * 1e-3))["positions_mm"]
        np.testing.assert_array_equal(verts, want)
        ref._last_ns = None
    # a stamp going back (a replay seeking back, a restarted source) is not held back
    assert core.step(rotated_armature(profile, T0, 0.0)) is not None
    # the rate follows sensor time, not wall time: the same stamp twice gives one mesh
    assert core.step(rotated_armature(profile, T0, 0.0)) is None


def _bad(profile, **fields):
    msg = rest_armature(profile, T0)
    msg.update(fields)
    return msg


GARBAGE_POSES = {
    "six bones": lambda p: _bad(p, bone_names=["b"] * 6, parent_indices=[-1] * 6, positions_mm=np.zeros(18),
                                orientations_xyzw=np.tile([0, 0, 0, 1.0], 6)),
    "eight bones": lambda p: _bad(p, positions_mm=np.zeros(24), orientations_xyzw=np.tile([0, 0, 0, 1.0], 8)),
    "positions not a multiple of 3": lambda p: _bad(p, positions_mm=np.zeros(20)),
    "quaternions not a multiple of 4": lambda p: _bad(p, orientations_xyzw=np.zeros(27)),
    "empty": lambda p: _bad(p, positions_mm=np.zeros(0), orientations_xyzw=np.zeros(0)),
    "nan position": lambda p: _bad(p, positions_mm=np.r_[np.nan, np.zeros(20)]),
    "inf quaternion": lambda p: _bad(p, orientations_xyzw=np.r_[np.tile([0, 0, 0, 1.0], 6), [0, 0, np.inf, 1.0]]),
}


@pytest.mark.parametrize("case", list(GARBAGE_POSES))
def test_skin_rejects_and_counts_garbage_and_keeps_going(profile, reg, skin, case):
    core = SkinCore(profile, SkinConfig(vertices=2000), mesh_rig(profile, 2000))
    bad = roundtrip(reg, msgs.ARMATURE_POSE, GARBAGE_POSES[case](profile))
    assert core.step(bad) is None and core.step(bad) is None
    assert core.rejected == 2
    out = core.step(rest_armature(profile, T0))        # same stamp: garbage did not take the rate slot
    assert out is not None and np.isfinite(out["positions_mm"]).all()


def test_skin_config_is_validated():
    with pytest.raises(ValueError, match="100 vertices"):
        SkinConfig(vertices=10)
    with pytest.raises(ValueError, match="positive"):
        SkinConfig(vertices=2000, max_rate_hz=0.0)


# --- the node over real Zenoh -------------------------------------------------------------------

@pytest.fixture(scope="module")
def ref_model(tmp_path_factory):
    """The 2018 weights (the repository's fixture copy) as ONNX, declared in mm (the node's mechanics; the
    pixel convention is tested in tests/model/test_model_pixels.py): its input ranges are the profile's."""
    from softtwin.model.matlab_import import load_matlab_json
    from softtwin.model.onnx_export import export_onnx
    from softtwin.model.outputs import ModelOutputs

    path = tmp_path_factory.mktemp("node") / "ref.onnx"
    export_onnx(load_matlab_json(REF_JSON).with_names(output_units="mm"), path, metadata=ModelOutputs().metadata())
    return path


class Collector:
    def __init__(self, session, key: str, reg, type_name: str) -> None:
        self.messages: list[dict] = []
        self.encodings: list[str] = []
        self._cv = threading.Condition()
        self._reg, self._type = reg, type_name
        self._sub = session.declare_subscriber(key, self._on)

    def _on(self, sample) -> None:
        msg = self._reg.decode(self._type, sample.payload.to_bytes())
        with self._cv:
            self.messages.append(msg)
            self.encodings.append(str(sample.encoding))
            self._cv.notify_all()

    def wait_for(self, n: int, timeout: float = 10.0) -> list[dict]:
        with self._cv:
            self._cv.wait_for(lambda: len(self.messages) >= n, timeout)
            return list(self.messages)


def wait_until(cond, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.02)
    return cond()


def sensor_frame(profile, t_ns: int, i: int) -> dict:
    mid = np.array(profile.sensors.range_counts, dtype=np.float64).mean(axis=1)
    names = list(profile.sensors.channel_names)
    return {"header": msgs.header(t_ns, "base"), "source": "test", "sample_index": i, "channel_names": names,
            "units": ["count"] * len(names), "values": mid + i}


def raw_publisher(session, key: str, type_name: str):
    return session.declare_publisher(key, encoding=zenoh.Encoding(msgs.zenoh_encoding(type_name)),
                                     congestion_control=zenoh.CongestionControl.BLOCK)


def test_node_counts_undecodable_payloads_keeps_going_and_publishes_diagnostics(zenoh_pair, profile, reg, ref_model):
    from softtwin.model.ffnn_stage import FfnnCore

    a, b, _ = zenoh_pair
    node = StageNode(a, BELLOWS_STAGES["ffnn"], FfnnCore(profile, model_path=ref_model), ROBOT, reg)
    try:
        markers = Collector(b, keys.data_key(ROBOT, "markers"), reg, msgs.MARKER_SET)
        diag = Collector(b, keys.diag_key(ROBOT, "ffnn"), reg, msgs.STAGE_DIAGNOSTICS)
        pub = raw_publisher(b, keys.data_key(ROBOT, "sensors/raw"), msgs.SENSOR_FRAME)
        assert wait_until(lambda: pub.matching_status.matching), "the node's subscriber never matched"
        good1 = reg.encode(msgs.SENSOR_FRAME, sensor_frame(profile, T0 + 1, 1))
        good2 = reg.encode(msgs.SENSOR_FRAME, sensor_frame(profile, T0 + 2, 2))
        for payload in (good1, b"\x00\x01\x02 not cdr at all \xff\xfe", good1[: len(good1) // 2], b"", good2):
            pub.put(payload)
        got = markers.wait_for(2)
        c = node.counters
        # the markers can reach the collector before the node's own counter is incremented
        assert wait_until(lambda: (c.in_count, c.out_count) == (5, 2)), c
        assert (c.in_count, c.decode_error_count, c.out_count, c.step_error_count) == (5, 3, 2, 0), c
        assert [msgs.stamp_to_ns(m["header"]["stamp"]) for m in got] == [T0 + 1, T0 + 2]
        assert markers.encodings[0].startswith("application/cdr") and "MarkerSet" in markers.encodings[0]
        assert all(np.isfinite(m["positions"]).all() and len(m["positions"]) == 12 for m in got)

        # diagnostics about once a second, decodable, with the totals; two windows after the
        # traffic, so the last one is quiet
        n0 = len(diag.messages)
        d = diag.wait_for(max(n0 + 2, 3), timeout=6.0)
        assert len(d) >= max(n0 + 2, 3), f"{len(d)} diagnostics, {n0} before the wait"
        stamps = np.array([msgs.stamp_to_ns(m["header"]["stamp"]) for m in d]) / 1e9
        assert np.all((np.diff(stamps) > 0.7) & (np.diff(stamps) < 2.0)), np.diff(stamps)
        last = d[-1]
        assert last["stage"] == "ffnn" and last["robot"] == ROBOT and last["header"]["frame_id"] == ROBOT
        assert (last["in_count"], last["out_count"], last["decode_error_count"], last["step_error_count"]) == \
            (5, 2, 3, 0), last
        assert 0.7 < last["window_s"] < 2.0
        assert last["rate_in_hz"] == 0.0 and last["rate_out_hz"] == 0.0, last
        assert any(m["rate_in_hz"] > 0 for m in d) and any(m["step_time_p50_us"] > 0 for m in d)
    finally:
        node.close()


class FlakyCore:
    """The real shape core, except that it raises on a chosen stamp or returns an unencodable message."""

    def __init__(self, profile, raise_on: int, unencodable_on: int) -> None:
        self.core = ShapeCore(profile)
        self.raise_on, self.unencodable_on = raise_on, unencodable_on

    def step(self, message: dict):
        t = msgs.stamp_to_ns(message["header"]["stamp"])
        if t == self.raise_on:
            raise RuntimeError("boom")
        out = self.core.step(message)
        if t == self.unencodable_on:
            out["spline"] = {"header": out["spline"]["header"], "dims": "not a number"}
        return out


def test_node_counts_a_raising_core_as_step_error_and_keeps_going(zenoh_pair, profile, reg):
    a, b, _ = zenoh_pair
    node = StageNode(a, BELLOWS_STAGES["shape"], FlakyCore(profile, raise_on=T0 + 2, unencodable_on=T0 + 3), ROBOT, reg,
                     diag_period_s=0.2)
    try:
        arm = Collector(b, keys.data_key(ROBOT, "armature"), reg, msgs.ARMATURE_POSE)
        spline = Collector(b, keys.data_key(ROBOT, "spline"), reg, msgs.SPLINE)
        diag = Collector(b, keys.diag_key(ROBOT, "shape"), reg, msgs.STAGE_DIAGNOSTICS)
        pub = StreamPublisher(b, keys.data_key(ROBOT, "markers"), msgs.MARKER_SET, reg)
        assert wait_until(lambda: pub.matched)
        for i in range(1, 6):
            pub.put(marker_msg(arc(profile, 60.0), t_ns=T0 + i))
        got = arm.wait_for(4)
        c = node.counters
        assert wait_until(lambda: c.in_count == 5), c
        # 2 raised (counted, nothing published); 3 published its armature but not its spline (counted)
        assert (c.in_count, c.step_error_count, c.decode_error_count) == (5, 2, 0), c
        assert [msgs.stamp_to_ns(m["header"]["stamp"]) for m in got] == [T0 + 1, T0 + 3, T0 + 4, T0 + 5]
        assert [msgs.stamp_to_ns(m["header"]["stamp"]) for m in spline.wait_for(3)] == [T0 + 1, T0 + 4, T0 + 5]
        assert wait_until(lambda: c.out_count == 4), c     # counted just after the last put
        assert wait_until(lambda: any(m["step_error_count"] == 2 for m in diag.messages), timeout=5), diag.messages[-1:]
    finally:
        node.close()


class SlowCore:
    """The real shape core behind a slow step, so a sample is in flight when the node closes."""

    def __init__(self, profile, delay_s: float) -> None:
        self.core = ShapeCore(profile)
        self.delay_s = delay_s
        self.entered = threading.Event()

    def step(self, message: dict):
        self.entered.set()
        time.sleep(self.delay_s)
        return self.core.step(message)


def test_node_close_while_a_sample_is_in_flight_waits_for_it_and_does_not_raise(zenoh_pair, profile, reg):
    a, b, _ = zenoh_pair
    core = SlowCore(profile, delay_s=0.4)
    node = StageNode(a, BELLOWS_STAGES["shape"], core, ROBOT, reg)
    arm = Collector(b, keys.data_key(ROBOT, "armature"), reg, msgs.ARMATURE_POSE)
    pub = StreamPublisher(b, keys.data_key(ROBOT, "markers"), msgs.MARKER_SET, reg)
    assert wait_until(lambda: pub.matched)
    pub.put(marker_msg(arc(profile, 60.0), t_ns=T0 + 1))
    assert core.entered.wait(5.0)
    node.close()                       # the step is still sleeping: close must not pull the publishers away
    c = node.counters
    assert (c.in_count, c.out_count, c.step_error_count) == (1, 1, 0), c
    assert len(arm.wait_for(1, timeout=3.0)) == 1
    pub.put(marker_msg(arc(profile, 60.0), t_ns=T0 + 2))    # after close: ignored, nothing raised
    time.sleep(0.3)
    assert c.out_count == 1 and c.step_error_count == 0
