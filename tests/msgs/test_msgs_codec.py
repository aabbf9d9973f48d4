"""Round trips, byte identity with mcap_ros2, defaults, numpy handling, encode errors."""

from __future__ import annotations

import io

import numpy as np
import pytest
from mcap_ros2._cdr import CdrWriter, EncapsulationKind
from mcap_ros2._dynamic import _write_complex_type, generate_dynamic, serialize_dynamic
from mcap_ros2._vendor.rosidl_adapter.parser import parse_message_string

from softtwin import msgs
from softtwin.msgs import MessageError

SHIPPED = [
    msgs.SENSOR_FRAME, msgs.MARKER_SET, msgs.SPLINE, msgs.ARMATURE_POSE, msgs.MESH_VERTICES,
    msgs.MESH_TOPOLOGY, msgs.STAGE_DIAGNOSTICS, msgs.CURVATURE, msgs.COMPRESSED_IMAGE, msgs.HEADER, msgs.TIME,
    msgs.MARKER_ARRAY, msgs.MARKER, msgs.TF_MESSAGE,
    # what the visualisation types depend on, vendored with them
    "builtin_interfaces/msg/Duration", "std_msgs/msg/ColorRGBA", "geometry_msgs/msg/Point", "geometry_msgs/msg/Pose",
    "geometry_msgs/msg/Quaternion", "geometry_msgs/msg/Vector3", "geometry_msgs/msg/Transform",
    "geometry_msgs/msg/TransformStamped", "visualization_msgs/msg/MeshFile", "visualization_msgs/msg/UVCoordinate",
]


# mcap_ros2 0.6 raises "Default value for primitive types cannot be an array" when it encodes
# a fixed array that has a default in the .msg; its decoder still reads our bytes.
MCAP_ROS2_CANNOT_ENCODE = {"st_test_msgs/msg/Defaults"}


def test_type_name_constants_are_loaded(registry):
    assert sorted(SHIPPED) == registry.type_names()


@pytest.mark.parametrize("seed", range(6))
def test_round_trip_every_type(test_registry, helpers, seed):
    rng = np.random.default_rng(seed)
    for t in test_registry.type_names():
        msg = helpers.random_message(test_registry, t, rng, empty=(seed == 0))
        data = test_registry.encode(t, msg)
        assert data[:4] == b"\x00\x01\x00\x00"
        back = test_registry.decode(t, data)
        helpers.assert_same(msg, back, t)
        assert test_registry.encode(t, back) == data  # decoded output is valid input


@pytest.mark.parametrize("seed", range(6))
def test_bytes_identical_to_mcap_ros2(test_registry, helpers, seed):
    rng = np.random.default_rng(100 + seed)
    for t in test_registry.type_names():
        text = test_registry.schema_text(t)
        ref_encode = serialize_dynamic(t, text)[t]
        ref_decode = generate_dynamic(t, text)[t]
        msg = helpers.random_message(test_registry, t, rng, empty=(seed == 0))
        ours = test_registry.encode(t, msg)
        helpers.assert_same(helpers.from_ros(ref_decode(ours)), msg, t)
        if t in MCAP_ROS2_CANNOT_ENCODE:
            continue
        assert ours == ref_encode(helpers.to_plain(msg)), t
        helpers.assert_same(test_registry.decode(t, ref_encode(helpers.to_plain(msg))), msg, t)


def test_short_type_names_accepted(registry):
    m = {"header": msgs.header(1), "mesh_id": "m"}
    a = registry.encode("softtwin_msgs/MeshVertices", m)
    assert a == registry.encode("softtwin_msgs/msg/MeshVertices", m)
    assert registry.decode("softtwin_msgs/MeshVertices", a)["mesh_id"] == "m"
    assert registry.codec("softtwin_msgs/MeshVertices") is registry.codec(msgs.MESH_VERTICES)
    with pytest.raises(MessageError, match="unknown message type"):
        registry.encode("softtwin_msgs/msg/Nope", {})


def test_defaults_from_msg_file(test_registry):
    d = test_registry.defaults("st_test_msgs/msg/Defaults")
    assert d["x"] == 0.5 and d["n"] == -3 and d["on"] is True
    assert d["name"] == "default name" and d["bare"] == "plain"
    assert d["seq"].tolist() == [1, 2, 3] and d["fixed"].tolist() == [1.5, 2.5, 3.5]
    assert d["names"] == ["a", "b,c", "d"] and d["small"].tolist() == [1, 2]
    p = test_registry.decode("st_test_msgs/Point", test_registry.encode("st_test_msgs/Point", {"y": 2.0}))
    assert p == {"x": 0.5, "y": 2.0, "z": 0}
    n = test_registry.defaults("st_test_msgs/msg/Nested")
    assert n["pair"] == [{"x": 0.5, "y": 0.0, "z": 0}] * 2 and n["points"] == [] and n["empty"] == {}


def test_missing_fields_match_mcap_ros2(registry, helpers):
    for t in SHIPPED:
        text = registry.schema_text(t)
        defaults = registry.defaults(t)
        assert registry.encode(t, {}) == serialize_dynamic(t, text)[t](helpers.to_plain(defaults))


def test_constants_exposed(test_registry, registry):
    assert registry.constants(msgs.ARMATURE_POSE) == {"NO_PARENT": -1}
    assert registry.constants(msgs.MARKER_SET) == {"DIMS_2D": 2, "DIMS_3D": 3}
    c = test_registry.constants("st_test_msgs/msg/AllPrimitives")
    assert c == {
        "B_TRUE": True, "I8_MIN": -128, "U64_MAX": 2**64 - 1, "PI": 3.14159,
        "GREETING": "hello world", "BARE": "unquoted text", "BYTE_HEX": 127,
    }
    assert test_registry.constants("st_test_msgs/Empty") == {"ANSWER": 42}
    assert test_registry.decode("st_test_msgs/Empty", test_registry.encode("st_test_msgs/Empty", {})) == {}


def test_numpy_inputs(registry):
    t = msgs.MARKER_SET
    pos = np.arange(30.0).reshape(10, 3)
    ref = registry.encode(t, {"dims": 3, "ids": list(range(10)), "positions": pos.ravel().tolist()})
    variants = [
        {"dims": 3, "ids": np.arange(10), "positions": pos},  # int64 ids, 2-D positions
        {"dims": np.uint8(3), "ids": tuple(range(10)), "positions": pos.astype(">f8")},  # big-endian
        {"dims": 3, "ids": np.arange(10, dtype=np.uint16), "positions": np.asfortranarray(pos)},
        {"dims": 3, "ids": np.arange(20)[::2] // 2, "positions": np.stack([pos.ravel()] * 2, axis=1)[:, 0]},
        {"dims": 3, "ids": range(10), "positions": pos.astype(np.float32)},
    ]
    for v in variants:
        assert registry.encode(t, v) == ref
    img = {"format": "jpeg", "data": b"\xff\xd8\xff\xe0"}
    ref_img = registry.encode(msgs.COMPRESSED_IMAGE, {"format": "jpeg", "data": [255, 216, 255, 224]})
    for data in (b"\xff\xd8\xff\xe0", bytearray(b"\xff\xd8\xff\xe0"), memoryview(b"\xff\xd8\xff\xe0"),
                 np.frombuffer(b"\xff\xd8\xff\xe0", np.uint8)):
        assert registry.encode(msgs.COMPRESSED_IMAGE, dict(img, data=data)) == ref_img


def test_decoded_arrays_are_numpy_views(registry):
    pos = np.random.default_rng(0).random(3000)
    data = registry.encode(msgs.SPLINE, {"points_mm": pos, "knot_s_mm": [1.0]})
    msg = registry.decode(msgs.SPLINE, data)
    assert isinstance(msg["points_mm"], np.ndarray) and msg["points_mm"].dtype == np.float64
    assert msg["points_mm"].flags.aligned and np.array_equal(msg["points_mm"], pos)
    view = registry.decode(msgs.SPLINE, data, copy_unaligned=False)["points_mm"]
    assert np.shares_memory(view, np.frombuffer(data, np.uint8)) and not view.flags.writeable
    mesh = registry.encode(msgs.MESH_VERTICES, {"positions_mm": np.ones(300, np.float32)})
    arr = registry.decode(msgs.MESH_VERTICES, mesh)["positions_mm"]
    assert np.shares_memory(arr, np.frombuffer(mesh, np.uint8)) and arr.flags.aligned  # zero-copy
    assert registry.decode(msgs.MESH_VERTICES, bytearray(mesh))["positions_mm"].tolist() == [1.0] * 300
    assert registry.decode(msgs.MESH_VERTICES, memoryview(mesh))["positions_mm"].size == 300


def test_big_endian_payload_decodes(test_registry, helpers):
    rng = np.random.default_rng(7)
    for t in ["st_test_msgs/msg/Nested", "st_test_msgs/msg/AllArrays", msgs.ARMATURE_POSE]:
        msg = helpers.random_message(test_registry, t, rng)
        text = test_registry.schema_text(t)
        out = io.BytesIO()
        writer = CdrWriter(out, kind=EncapsulationKind.CDR_BE)
        defs = {}
        for d in [test_registry.definition(t)] + [test_registry.definition(x) for x in test_registry.dependencies(t)]:
            spec = parse_message_string(d.package, d.name, d.text)
            defs[d.short_name] = spec
        root = defs[test_registry.definition(t).short_name]
        _write_complex_type(root.msg_name, root.fields, defs, helpers.to_plain(msg), writer)
        assert out.getvalue()[:2] == b"\x00\x00"
        helpers.assert_same(test_registry.decode(t, out.getvalue()), msg, t)
        assert text  # the schema text parses (exercised above through the same definitions)


def test_stamp_helpers():
    assert msgs.stamp_from_ns(1_700_000_000_123_456_789) == {"sec": 1_700_000_000, "nanosec": 123_456_789}
    assert msgs.stamp_from_ns(-1_700_000_000) == {"sec": -2, "nanosec": 300_000_000}
    for t in (0, 1, 999_999_999, 1_000_000_000, -1, 1_700_000_000_123_456_789):
        assert msgs.stamp_to_ns(msgs.stamp_from_ns(t)) == t
    h = msgs.header(5_000_000_001, "base")
    assert h == {"stamp": {"sec": 5, "nanosec": 1}, "frame_id": "base"}
    reg = msgs.SchemaRegistry.default()
    m = reg.decode(msgs.MARKER_SET, reg.encode(msgs.MARKER_SET, {"header": h}))
    assert msgs.header_ns(m) == 5_000_000_001


def test_encodings(registry):
    assert msgs.zenoh_encoding(msgs.ARMATURE_POSE) == "application/cdr;softtwin_msgs/msg/ArmaturePose"
    assert msgs.zenoh_encoding("softtwin_msgs/ArmaturePose") == "application/cdr;softtwin_msgs/msg/ArmaturePose"
    assert msgs.zenoh_encoding("sensor_msgs/CompressedImage") == "application/cdr;sensor_msgs/msg/CompressedImage"
    for t in registry.type_names():
        assert msgs.type_from_encoding(msgs.zenoh_encoding(t)) == t
    assert msgs.type_from_encoding("application/cdr;softtwin_msgs/ArmaturePose") == msgs.ARMATURE_POSE
    for bad in ["application/json", "application/cdr", "application/cdr;", "application/cdr;nope/msg/X",
                "text/plain;softtwin_msgs/msg/ArmaturePose", "", None, 42,
                "application/cdr; softtwin_msgs/msg/ArmaturePose"]:
        assert msgs.type_from_encoding(bad) is None
    with pytest.raises(MessageError):
        msgs.zenoh_encoding("softtwin_msgs/msg/Unknown")


BAD_ENCODES = [
    # (type, message, field path in the error, words in the reason)
    (msgs.MARKER_SET, {"bogus": 1}, "", "unknown field"),
    (msgs.MARKER_SET, {"header": {"stamp": {"sec": 1, "nsec": 2}}}, "header.stamp", "unknown field"),
    (msgs.MARKER_SET, {"header": "now"}, "header", "expected a dict"),
    (msgs.MARKER_SET, {"header": {"stamp": 5}}, "header.stamp", "expected a dict"),
    (msgs.MARKER_SET, {"header": {"stamp": {"sec": 1.5}}}, "header.stamp.sec", "integer"),
    (msgs.MARKER_SET, {"header": {"stamp": {"sec": 2**31}}}, "header.stamp.sec", "range"),
    (msgs.MARKER_SET, {"header": {"stamp": {"nanosec": -1}}}, "header.stamp.nanosec", "range"),
    (msgs.MARKER_SET, {"header": {"frame_id": b"base"}}, "header.frame_id", "str"),
    (msgs.MARKER_SET, {"dims": 256}, "dims", "range"),
    (msgs.MARKER_SET, {"dims": "3"}, "dims", "integer"),
    (msgs.MARKER_SET, {"dims": None}, "dims", "integer"),
    (msgs.MARKER_SET, {"source": 3}, "source", "str"),
    (msgs.MARKER_SET, {"source": "\ud800"}, "source", "UTF-8"),
    (msgs.MARKER_SET, {"ids": [1, 2, -3]}, "ids", "element 2"),
    (msgs.MARKER_SET, {"ids": [1, 2.5]}, "ids", "element 1"),
    (msgs.MARKER_SET, {"ids": np.array([1.0, 2.0])}, "ids", "dtype float64"),
    (msgs.MARKER_SET, {"ids": np.array([1, -2])}, "ids", "range"),
    (msgs.MARKER_SET, {"ids": "123"}, "ids", "expected a list"),
    (msgs.MARKER_SET, {"ids": 5}, "ids", "expected a list"),
    (msgs.MARKER_SET, {"positions": [1.0, "x"]}, "positions", "element 1"),
    (msgs.MARKER_SET, {"positions": [[1.0, 2.0]]}, "positions", "element 0"),
    (msgs.MARKER_SET, {"positions": np.array(["a"])}, "positions", "dtype"),
    (msgs.MARKER_SET, {"positions": np.array([1 + 2j])}, "positions", "dtype"),
    (msgs.MARKER_SET, {"positions": np.float64(1.0)}, "positions", "expected a list"),
    (msgs.MARKER_SET, {"positions": np.array(1.0)}, "positions", "0-d"),
    (msgs.MARKER_SET, {"confidence": {"a": 1}}, "confidence", "expected a list"),
    (msgs.ARMATURE_POSE, {"relative_to_parent": "yes"}, "relative_to_parent", "bool"),
    (msgs.ARMATURE_POSE, {"relative_to_parent": 2}, "relative_to_parent", "bool"),
    (msgs.ARMATURE_POSE, {"bone_names": "bone"}, "bone_names", "list"),
    (msgs.ARMATURE_POSE, {"bone_names": ["a", 1]}, "bone_names[1]", "str"),
    (msgs.ARMATURE_POSE, {"parent_indices": [2**31]}, "parent_indices", "range"),
    (msgs.COMPRESSED_IMAGE, {"data": "jpeg"}, "data", "expected a list"),
    (msgs.COMPRESSED_IMAGE, {"data": [256]}, "data", "element 0"),
    ("st_test_msgs/msg/AllArrays", {"fixed_f64": [1.0, 2.0]}, "fixed_f64", "exactly 3"),
    ("st_test_msgs/msg/AllArrays", {"fixed_u8": b"12345"}, "fixed_u8", "exactly 4"),
    ("st_test_msgs/msg/AllArrays", {"bounded_i32": np.arange(6)}, "bounded_i32", "bound of 5"),
    ("st_test_msgs/msg/AllArrays", {"bounded_strings": ["a", "b", "c", "d"]}, "bounded_strings", "bound of 3"),
    ("st_test_msgs/msg/AllArrays", {"bounded_strings": ["abcde"]}, "bounded_strings[0]", "bound of 4"),
    ("st_test_msgs/msg/AllArrays", {"fixed_strings": ["a"]}, "fixed_strings", "exactly 2"),
    ("st_test_msgs/msg/AllArrays", {"bools": [True, 2]}, "bools", "element 1"),
    ("st_test_msgs/msg/AllArrays", {"bools": np.array([0, 2])}, "bools", "0 or 1"),
    ("st_test_msgs/msg/AllPrimitives", {"bounded_s": "123456789"}, "bounded_s", "bound of 8"),
    ("st_test_msgs/msg/AllPrimitives", {"f32": 1e300}, "f32", "float32"),
    ("st_test_msgs/msg/AllPrimitives", {"u64": 2**64}, "u64", "range"),
    ("st_test_msgs/msg/AllPrimitives", {"flag": "true"}, "flag", "bool"),
    ("st_test_msgs/msg/Nested", {"points": [{"x": 1.0}, {"w": 2.0}]}, "points[1]", "unknown field"),
    ("st_test_msgs/msg/Nested", {"points": [{"x": 1.0}, {"x": "a"}]}, "points[1].x", "float64"),
    ("st_test_msgs/msg/Nested", {"points": {"x": 1.0}}, "points", "list"),
    ("st_test_msgs/msg/Nested", {"pair": [{}]}, "pair", "exactly 2"),
    ("st_test_msgs/msg/Nested", {"few": [{}] * 4}, "few", "bound of 3"),
    ("st_test_msgs/msg/Nested", {"point": [1, 2, 3]}, "point", "expected a dict"),
    ("st_test_msgs/msg/Nested", {"empty": {"x": 1}}, "empty", "unknown field"),
    ("st_test_msgs/msg/Nested", {"alignments": [{"s": None}]}, "alignments[0].s", "str"),
    ("st_test_msgs/msg/Nested", {"prims": {"i8": 128}}, "prims.i8", "range"),
]


@pytest.mark.parametrize("type_name,msg,field,words", BAD_ENCODES)
def test_encode_errors_name_the_field(test_registry, type_name, msg, field, words):
    with pytest.raises(MessageError) as info:
        test_registry.encode(type_name, msg)
    err = info.value
    assert isinstance(err, ValueError)
    assert err.field == field, str(err)
    assert words in str(err), str(err)
    assert test_registry.canonical(type_name) in str(err)


def test_encode_rejects_non_dict(registry):
    for bad in (None, [], "x", 3, np.zeros(3)):
        with pytest.raises(MessageError, match="expected a dict"):
            registry.encode(msgs.MARKER_SET, bad)


def test_error_pickles():
    import pickle

    err = MessageError("bad", "x", "pkg/msg/T").prefix("outer")
    back = pickle.loads(pickle.dumps(err))
    assert str(back) == str(err) == "pkg/msg/T field 'outer.x': bad"
