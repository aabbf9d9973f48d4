"""The viz core driven directly by the real shape and skin cores: what a viewer gets, and garbage."""

from __future__ import annotations

import numpy as np
import pytest
import viz_helpers
from mcap_ros2._dynamic import generate_dynamic

from softtwin import msgs
from softtwin.msgs import SchemaRegistry
from softtwin.pipeline.runner import PipelineConfig, make_core
from softtwin.profiles import load_profile
from softtwin.skin.mesh import signed_volume
from softtwin.viz.core import MARKER_SOURCES, VizConfig, VizCore
from softtwin.viz.decimate import decimate
from softtwin.viz.frames import HierarchyError, to_base, to_parent_relative, topological_order

PROFILE = load_profile("bellows-finger")
REG = SchemaRegistry.default()
T0 = 1_760_000_000_000_000_000
MARKER = REG.constants(msgs.MARKER)


def bent_markers(k: float) -> np.ndarray:
    return viz_helpers.bent_markers(PROFILE, k)


def roundtrip(type_name: str, message: dict) -> dict:
    return REG.decode(type_name, REG.encode(type_name, message))


class Chain:
    """shape -> skin -> viz as the pipeline wires them, every message through CDR."""

    def __init__(self, rate_hz: float = 30.0, vertices: int = 2000):
        config = PipelineConfig(source="none", mesh_vertices=vertices, viz_rate_hz=rate_hz)
        self.shape = make_core("shape", PROFILE, config)
        self.skin = make_core("skin", PROFILE, config)
        self.viz = make_core("viz", PROFILE, config, "f1")
        self.viz.feed("mesh/topology", roundtrip(msgs.MESH_TOPOLOGY, self.skin.topology_message(msgs.header(T0))))

    def frame(self, k: int, period_ns: int = 10_000_000, truth: bool = True):
        hdr = msgs.header(T0 + k * period_ns, "base")
        markers = roundtrip(msgs.MARKER_SET, {"header": hdr, "source": "ffnn", "units": "mm", "dims": 2,
                                              "ids": np.arange(6, dtype=np.uint32), "positions": bent_markers(k)})
        self.viz.feed("markers", markers)
        if truth:
            self.viz.feed("truth/markers", dict(markers, source="truth"))
        out = self.shape.step(markers)
        self.viz.feed("spline", roundtrip(msgs.SPLINE, out["spline"]))
        arm = roundtrip(msgs.ARMATURE_POSE, out["armature"])
        mesh = self.skin.step(arm)
        if mesh is not None:
            self.viz.feed("mesh", roundtrip(msgs.MESH_VERTICES, mesh))
        return arm, self.viz.step(arm)


@pytest.fixture(scope="module")
def chain_output():
    chain = Chain()
    outs = [out for k in range(40) if (out := chain.frame(k)[1]) is not None]
    return chain, outs


def by_ns(marker_array: dict) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    for m in marker_array["markers"]:
        out.setdefault(m.get("ns", ""), []).append(m)
    return out


def test_rate_limited_to_the_viewer_rate_in_sensor_time(chain_output):
    chain, outs = chain_output
    # 40 armatures at 100 Hz, 30 Hz limit: every 4th (t = 0, 40, 80, ... ms), the rest skipped
    assert len(outs) == 10 and chain.viz.skipped == 30 and chain.viz.rejected == 0
    stamps = [msgs.stamp_to_ns(o["viz/tf"]["transforms"][0]["header"]["stamp"]) for o in outs]
    assert np.all(np.diff(stamps) == 40_000_000)


def test_every_marker_array_is_the_whole_twin(chain_output):
    _, outs = chain_output
    for out in outs:
        ma = out["viz/markers"]
        assert ma["markers"][0]["action"] == MARKER["DELETEALL"]  # a seek or a late joiner sees this message only
        groups = by_ns(ma)
        assert set(groups) == {"", "mesh", "markers/predicted", "markers/truth", "spline", "bones"}
        assert all(m["header"]["frame_id"] == "f1/base_link" for m in ma["markers"])
        (mesh,) = groups["mesh"]
        assert mesh["type"] == MARKER["TRIANGLE_LIST"] and mesh["points"].shape[0] % 3 == 0
        assert 300 <= mesh["points"].shape[0] <= 3 * VizConfig("f1").mesh_max_triangles
        assert 0 < mesh["color"]["a"] < 1  # translucent: the markers inside stay visible
        assert groups["markers/predicted"][0]["type"] == MARKER["SPHERE_LIST"]
        assert groups["markers/predicted"][0]["points"].shape == (6, 3)
        assert groups["spline"][0]["type"] == MARKER["LINE_STRIP"]
        assert [m["type"] for m in groups["bones"]] == [MARKER["ARROW"]] * len(PROFILE.bones)
        assert [m["id"] for m in groups["bones"]] == list(range(len(PROFILE.bones)))


def test_units_are_metres_and_shapes_agree(chain_output):
    chain, outs = chain_output
    out = outs[-1]
    groups = by_ns(out["viz/markers"])
    pts = groups["markers/predicted"][0]["points"]
    k = 36  # the frame of the last output
    assert np.allclose(pts[:, :2], bent_markers(k).reshape(-1, 2) * 1e-3, atol=1e-5) and np.all(pts[:, 2] == 0)
    assert np.all(pts * 2 ** 17 == np.round(pts * 2 ** 17))  # quantised: zstd-friendly mantissas
    mesh = groups["mesh"][0]["points"]
    assert 0.09 < np.ptp(mesh[:, 0]) + np.ptp(mesh[:, 1]) < 0.25  # an actuator about 110 mm long, bent
    arrows = groups["bones"]
    assert [round(a["scale"]["x"] * 1e3, 6) for a in arrows] == [b.length_mm for b in PROFILE.bones]


def test_tf_is_parent_relative_and_composes_to_the_base_frame_poses(chain_output):
    chain, outs = chain_output
    arm, _ = Chain().frame(36)
    tf = outs[-1]["viz/tf"]["transforms"]
    names = list(arm["bone_names"])
    assert [t["child_frame_id"] for t in tf] == [f"f1/{n}" for n in names]
    parents = np.asarray(arm["parent_indices"])
    assert [t["header"]["frame_id"] for t in tf] == ["f1/base_link" if p < 0 else f"f1/{names[p]}" for p in parents]
    lp = np.array([[t["transform"]["translation"][a] for a in "xyz"] for t in tf])
    lq = np.array([[t["transform"]["rotation"][a] for a in "xyzw"] for t in tf])
    p, q = to_base(lp, lq, parents, topological_order(parents))
    assert np.allclose(p, arm["positions_mm"].reshape(-1, 3) * 1e-3, atol=1e-9)
    assert np.allclose(np.abs((q * arm["orientations_xyzw"].reshape(-1, 4)).sum(axis=1)), 1.0, atol=1e-9)


def test_relative_armatures_give_the_same_tf():
    chain = Chain()
    arm, out = chain.frame(0)
    parents = np.asarray(arm["parent_indices"])
    lp, lq = to_parent_relative(arm["positions_mm"].reshape(-1, 3), arm["orientations_xyzw"].reshape(-1, 4), parents)
    rel = dict(arm, relative_to_parent=True, positions_mm=lp.ravel(), orientations_xyzw=lq.ravel())
    other = VizCore.from_profile(PROFILE, VizConfig("f1"))
    again = other.step(rel)
    for a, b in zip(out["viz/tf"]["transforms"], again["viz/tf"]["transforms"]):
        assert a["child_frame_id"] == b["child_frame_id"]
        assert np.allclose([a["transform"]["translation"][k] for k in "xyz"],
                           [b["transform"]["translation"][k] for k in "xyz"], atol=1e-12)


def test_outputs_encode_and_mcap_ros2_decodes_them(chain_output):
    _, outs = chain_output
    ma_type = generate_dynamic(msgs.MARKER_ARRAY, REG.schema_text(msgs.MARKER_ARRAY))[msgs.MARKER_ARRAY]
    tf_type = generate_dynamic(msgs.TF_MESSAGE, REG.schema_text(msgs.TF_MESSAGE))[msgs.TF_MESSAGE]
    ma = ma_type(REG.encode(msgs.MARKER_ARRAY, outs[-1]["viz/markers"]))
    mesh = next(m for m in ma.markers if m.ns == "mesh")
    ours = by_ns(outs[-1]["viz/markers"])["mesh"][0]["points"]
    assert np.array_equal(np.array([[p.x, p.y, p.z] for p in mesh.points]), ours)
    tf = tf_type(REG.encode(msgs.TF_MESSAGE, outs[-1]["viz/tf"]))
    assert [t.child_frame_id for t in tf.transforms] == [f"f1/{b.name}" for b in PROFILE.bones]


def test_stale_and_missing_sources_are_left_out():
    chain = Chain()
    chain.frame(0)
    viz = chain.viz
    # the truth stops: one second (sensor time) later it is gone from the picture, the others stay
    for k in range(1, 160):
        _, out = chain.frame(k, truth=False)
    last = [o for k in range(160, 170) if (o := chain.frame(k, truth=False)[1]) is not None][-1]
    assert "markers/truth" not in by_ns(last["viz/markers"]) and "markers/predicted" in by_ns(last["viz/markers"])
    fresh = VizCore.from_profile(PROFILE, VizConfig("f1"))
    arm, _ = Chain().frame(0)
    groups = by_ns(fresh.step(arm)["viz/markers"])  # no side input yet: bones only (and tf)
    assert set(groups) == {"", "bones"}
    assert viz.ignored == {}


@pytest.mark.parametrize("mutate", [
    lambda a: a.update(positions_mm=a["positions_mm"][:-1]),
    lambda a: a.update(orientations_xyzw=np.full_like(a["orientations_xyzw"], np.nan)),
    lambda a: a.update(orientations_xyzw=a["orientations_xyzw"] * 3.0),
    lambda a: a.update(parent_indices=np.roll(np.asarray(a["parent_indices"]), 1) * 0 + 1),
    lambda a: a.update(parent_indices=np.asarray(a["parent_indices"]) + 100),
    lambda a: a.update(bone_names=[]),
    lambda a: a.pop("header"),
    lambda a: a.update(header={"stamp": "soon"}),
])
def test_garbage_armatures_are_counted_never_raised(mutate):
    arm, _ = Chain().frame(0)
    arm = dict(arm)
    mutate(arm)
    viz = VizCore.from_profile(PROFILE, VizConfig("f1"))
    assert viz.step(arm) is None and viz.rejected == 1


def test_garbage_side_inputs_are_ignored_and_counted():
    chain = Chain()
    viz = chain.viz
    hdr = msgs.header(T0, "base")
    viz.feed("markers", {"header": hdr, "source": "footage", "units": "px", "dims": 2, "positions": np.ones(12)})
    viz.feed("truth/markers", {"header": hdr, "units": "mm", "dims": 4, "positions": np.ones(12)})
    viz.feed("spline", {"header": hdr, "dims": 3, "points_mm": np.array([1.0, np.inf, 2.0])})
    viz.feed("mesh", {"header": hdr, "mesh_id": "x", "vertex_count": 10, "positions_mm": np.ones(5)})
    viz.feed("mesh/topology", {"header": hdr, "mesh_id": "y", "vertex_count": 3, "triangle_indices": np.array([0, 1]),
                               "rest_positions_mm": np.ones(9)})
    viz.feed("camera/image", {"header": hdr})
    viz.feed("markers", {"no": "header"})
    assert viz.ignored == {"markers": 2, "truth/markers": 1, "spline": 1, "mesh": 1, "mesh/topology": 1,
                           "camera/image": 1}
    # a mesh of another topology is not drawn (counted), the rest is
    arm, _ = chain.frame(0)
    viz.feed("mesh", {"header": arm["header"], "mesh_id": "other", "vertex_count": 3, "positions_mm": np.zeros(9)})
    viz._last_ns = None
    groups = by_ns(viz.step(arm)["viz/markers"])
    assert "mesh" not in groups and "markers/predicted" in groups and viz.ignored["mesh"] == 2


def test_config_refusals():
    for kwargs in ({"robot": "a/**"}, {"robot": "f1", "rate_hz": 0}, {"robot": "f1", "mesh_max_triangles": 0},
                   {"robot": "f1", "mesh_alpha": 0}, {"robot": "f1", "marker_diameter_mm": -1}):
        with pytest.raises(ValueError):
            VizConfig(**kwargs)
    assert set(MARKER_SOURCES) == {"markers", "truth/markers", "footage/markers_mm"}


@pytest.mark.parametrize("vertices", [2000, 20_000])
def test_decimation_keeps_the_shape_within_budget(vertices):
    from softtwin.skin.mesh import bellows_rig

    rig = bellows_rig(PROFILE, vertices)
    dec = decimate(rig.rest_positions_mm, rig.triangles, 1000)
    assert 500 <= dec.triangles.shape[0] <= 1000
    small = rig.rest_positions_mm[dec.vertex_indices]
    # a subset of the real vertices, closed enough that the volume is within 10 %
    assert abs(signed_volume(small, dec.triangles) / signed_volume(rig.rest_positions_mm, rig.triangles) - 1) < 0.1
    assert np.array_equal(dec.gather(rig.rest_positions_mm), small[dec.triangles].reshape(-1, 3))
    whole = decimate(rig.rest_positions_mm, rig.triangles, 10 ** 7)
    assert whole.triangles.shape == rig.triangles.shape


def test_decimation_refuses_bad_indices():
    with pytest.raises(ValueError):
        decimate(np.zeros((3, 3)), np.array([[0, 1, 3]]), 10)


def test_hierarchy_errors():
    with pytest.raises(HierarchyError):
        topological_order(np.array([1, 0]))
    with pytest.raises(HierarchyError):
        topological_order(np.array([0]))
    assert list(topological_order(np.array([2, -1, 1]))) == [1, 2, 0]


def test_flex_finger_armature_draws_bones_and_frames():
    flex = load_profile("flex-finger")
    n = len(flex.bones)
    arm = {"header": msgs.header(T0, "base"), "bone_names": flex.bone_names, "parent_indices": flex.parent_indices,
           "relative_to_parent": False,
           "positions_mm": np.c_[np.array([b.rest_s_mm for b in flex.bones]), np.zeros((n, 2))].ravel(),
           "orientations_xyzw": np.tile([0.0, 0.0, 0.0, 1.0], n)}
    out = VizCore.from_profile(flex, VizConfig("flex1")).step(roundtrip(msgs.ARMATURE_POSE, arm))
    assert len(by_ns(out["viz/markers"])["bones"]) == n
    assert [t["child_frame_id"] for t in out["viz/tf"]["transforms"]] == [f"flex1/{b}" for b in flex.bone_names]


def test_side_inputs_must_be_streams_of_the_table():
    from softtwin.bus.node import StageSpec
    from softtwin.keys import InvalidKey

    with pytest.raises(InvalidKey):
        StageSpec("x", "armature", ("viz/tf",), side_inputs=("no/such/stream",))
