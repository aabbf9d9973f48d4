"""The .msg files, the ROS 2 package files, the vendored types, the parser and the schema texts."""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from mcap_ros2._dynamic import generate_dynamic, serialize_dynamic

from softtwin import msgs
from softtwin.msgs import SchemaError, SchemaRegistry
from softtwin.msgs.idl import parse_msg, parse_type

REPO = Path(__file__).resolve().parents[2]
DATA = REPO / "tests" / "data" / "msgs"
PKG = REPO / "schemas" / "softtwin_msgs"
VENDOR = REPO / "schemas" / "vendor"

# The brief of each message: field name -> type, in order.
EXPECTED_FIELDS = {
    "SensorFrame": ["std_msgs/Header header", "string source", "uint64 sample_index", "string[] channel_names",
                    "string[] units", "float64[] values"],
    "MarkerSet": ["std_msgs/Header header", "string source", "string units", "uint8 dims", "uint32[] ids",
                  "float64[] positions", "float32[] confidence"],
    "Spline": ["std_msgs/Header header", "string parameterisation", "uint8 dims", "float64 length_mm",
               "float64[] knot_s_mm", "float64[] sample_s_mm", "float64[] points_mm", "float64[] tangents"],
    "ArmaturePose": ["std_msgs/Header header", "string[] bone_names", "int32[] parent_indices",
                     "bool relative_to_parent", "float64[] positions_mm", "float64[] orientations_xyzw",
                     "string[] parameter_names", "float64[] parameters", "uint32[] free_parameter_indices"],
    "Curvature": ["std_msgs/Header header", "string source", "uint8 status", "float64 radius_mm",
                  "float64 curvature_per_mm", "float64 residual_mm", "uint32 point_count", "float64[] centre_px"],
    "MeshVertices": ["std_msgs/Header header", "string mesh_id", "uint32 vertex_count", "float32[] positions_mm"],
    "MeshTopology": ["std_msgs/Header header", "string mesh_id", "uint32 vertex_count", "uint32[] triangle_indices",
                     "float32[] rest_positions_mm"],
    "StageDiagnostics": ["std_msgs/Header header", "string stage", "string robot", "float64 window_s",
                         "uint64 in_count", "uint64 out_count", "uint64 dropped_count", "uint64 decode_error_count",
                         "uint64 step_error_count", "float64 rate_in_hz", "float64 rate_out_hz",
                         "float64 step_time_p50_us", "float64 step_time_p99_us", "float64 latency_p50_us",
                         "float64 latency_p99_us"],
}

# Upstream field lines of the vendored definitions (ROS 2 rcl_interfaces / common_interfaces).
VENDORED = {
    "builtin_interfaces/msg/Time.msg": ["int32 sec", "uint32 nanosec"],
    "std_msgs/msg/Header.msg": ["builtin_interfaces/Time stamp", "string frame_id"],
    "sensor_msgs/msg/CompressedImage.msg": ["std_msgs/Header header", "string format", "uint8[] data"],
    # the standard visualisation types of the viz stage (ROS 2 Jazzy) and what they depend on
    "builtin_interfaces/msg/Duration.msg": ["int32 sec", "uint32 nanosec"],
    "std_msgs/msg/ColorRGBA.msg": ["float32 r", "float32 g", "float32 b", "float32 a"],
    "geometry_msgs/msg/Point.msg": ["float64 x", "float64 y", "float64 z"],
    "geometry_msgs/msg/Quaternion.msg": ["float64 x 0", "float64 y 0", "float64 z 0", "float64 w 1"],
    "geometry_msgs/msg/Vector3.msg": ["float64 x", "float64 y", "float64 z"],
    "geometry_msgs/msg/Pose.msg": ["Point position", "Quaternion orientation"],
    "geometry_msgs/msg/Transform.msg": ["Vector3 translation", "Quaternion rotation"],
    "geometry_msgs/msg/TransformStamped.msg": ["std_msgs/Header header", "string child_frame_id",
                                               "Transform transform"],
    "visualization_msgs/msg/UVCoordinate.msg": ["float32 u", "float32 v"],
    "visualization_msgs/msg/MeshFile.msg": ["string filename", "uint8[] data"],
    "visualization_msgs/msg/Marker.msg": [
        "std_msgs/Header header", "string ns", "int32 id", "int32 type", "int32 action", "geometry_msgs/Pose pose",
        "geometry_msgs/Vector3 scale", "std_msgs/ColorRGBA color", "builtin_interfaces/Duration lifetime",
        "bool frame_locked", "geometry_msgs/Point[] points", "std_msgs/ColorRGBA[] colors", "string texture_resource",
        "sensor_msgs/CompressedImage texture", "UVCoordinate[] uv_coordinates", "string text", "string mesh_resource",
        "MeshFile mesh_file", "bool mesh_use_embedded_materials"],
    "visualization_msgs/msg/MarkerArray.msg": ["Marker[] markers"],
    "tf2_msgs/msg/TFMessage.msg": ["geometry_msgs/TransformStamped[] transforms"],
}


def _field_lines(text: str) -> list[str]:
    out = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if line and "=" not in line:
            out.append(" ".join(line.split()))
    return out


def test_cmakelists_lists_exactly_the_msg_files():
    cmake = (PKG / "CMakeLists.txt").read_text()
    listed = re.findall(r'"msg/([A-Za-z0-9]+\.msg)"', cmake)
    on_disk = sorted(p.name for p in (PKG / "msg").glob("*.msg"))
    assert sorted(listed) == on_disk and len(listed) == len(set(listed))
    assert "rosidl_generate_interfaces(${PROJECT_NAME}" in cmake
    assert re.search(r"DEPENDENCIES\s+builtin_interfaces\s+std_msgs", cmake)
    assert "ament_package()" in cmake


def test_package_xml():
    root = ET.parse(PKG / "package.xml").getroot()
    assert root.tag == "package" and root.get("format") == "3"
    assert root.findtext("name") == "softtwin_msgs"
    assert "rosidl_default_generators" in [e.text for e in root.findall("buildtool_depend")]
    assert {"std_msgs", "sensor_msgs", "builtin_interfaces"} <= {e.text for e in root.findall("depend")}
    assert root.findtext("member_of_group") == "rosidl_interface_packages"
    assert root.findtext("export/build_type") == "ament_cmake"


def test_messages_follow_the_brief(registry):
    for name, fields in EXPECTED_FIELDS.items():
        text = (PKG / "msg" / f"{name}.msg").read_text()
        assert text.startswith("# "), f"{name}.msg needs a comment line at the top"
        assert _field_lines(text) == fields, name
        mdef = registry.definition(f"softtwin_msgs/msg/{name}")
        assert mdef.fields[0].name == "header" and mdef.fields[0].type.base == "std_msgs/msg/Header"


def test_vendored_definitions():
    assert (VENDOR / "COLCON_IGNORE").is_file()
    readme = (VENDOR / "README.md").read_text()
    assert "Apache" in readme and "rcl_interfaces" in readme and "common_interfaces" in readme
    found = sorted(str(p.relative_to(VENDOR)) for p in VENDOR.rglob("*.msg"))
    assert found == sorted(VENDORED)
    for rel, lines in VENDORED.items():
        assert _field_lines((VENDOR / rel).read_text()) == lines, rel
        assert rel.split("/")[0] in readme


def test_default_registry_comes_from_the_package(registry):
    root = msgs.schemas_root()
    assert (root / "softtwin_msgs" / "msg" / "ArmaturePose.msg").is_file()
    assert SchemaRegistry.default() is registry
    assert registry.source(msgs.ARMATURE_POSE).endswith("ArmaturePose.msg")
    assert registry.type_names() == sorted(registry.type_names())


def test_schema_texts(test_registry):
    for t in test_registry.type_names():
        text = test_registry.schema_text(t)
        mdef = test_registry.definition(t)
        assert text.startswith(mdef.text.strip("\n"))
        deps = test_registry.dependencies(t)
        for dep in deps:
            pkg, _, name = dep.split("/")
            assert f"\n{'=' * 80}\nMSG: {pkg}/{name}\n" in text
        assert text.count("MSG: ") == len(deps)
        if any(f.type.base == "std_msgs/msg/Header" for f in mdef.fields):
            assert "MSG: std_msgs/Header" in text and "MSG: builtin_interfaces/Time" in text
        # mcap_ros2 parses it and finds every type
        assert t in generate_dynamic(t, text) and t in serialize_dynamic(t, text)
    assert "MSG: builtin_interfaces/Time" in test_registry.schema_text(msgs.HEADER)
    assert "MSG:" not in test_registry.schema_text(msgs.TIME)
    assert test_registry.dependencies("st_test_msgs/msg/Nested") == [
        "std_msgs/msg/Header", "builtin_interfaces/msg/Time", "st_test_msgs/msg/Point",
        "st_test_msgs/msg/AllPrimitives", "st_test_msgs/msg/Empty", "st_test_msgs/msg/Alignment"]


def test_parse_types():
    t = parse_type("string<=5[<=3]", "p")
    assert (t.base, t.string_bound, t.array, t.array_size) == ("string", 5, "bounded", 3)
    assert parse_type("Point[4]", "my_pkg").base == "my_pkg/msg/Point"
    assert parse_type("geometry_msgs/Pose[]", "p").array == "unbounded"
    assert str(parse_type("geometry_msgs/Pose[<=2]", "p")) == "geometry_msgs/Pose[<=2]"
    for bad in ["float", "int32[0]", "string<=0", "int32<=3", "pkg/lower", "a/b/C/D", "time", "float64[<=]", "x[-1]"]:
        with pytest.raises(SchemaError):
            parse_type(bad, "p")


@pytest.mark.parametrize("text,words", [
    ("int32", "missing field name"),
    ("int32 Bad", "invalid field name"),
    ("int32 a\nint32 a", "duplicate"),
    ("int32 x 1.5", "invalid int32"),
    ("uint8 x 256", "outside"),
    ("bool b maybe", "bool value"),
    ("int32[2] v [1, 2, 3]", "does not fit"),
    ("int32[] v 1, 2", "must be written"),
    ("int32 lower=1", "invalid constant name"),
    ("int32[] ARR=[1]", "primitive type"),
    ("std_msgs/Header h 0", "cannot have a default"),
    ("string<=2 s 'abc'", "longer than"),
    ("wibble x", "unknown primitive"),
])
def test_parse_errors_name_the_line(text, words):
    with pytest.raises(SchemaError) as info:
        parse_msg("p", "T", "# comment\n" + text)
    assert words in str(info.value) and "p/msg/T.msg line" in str(info.value)


def test_parse_comments_and_values():
    mdef = parse_msg("p", "T", "# top\n\tfloat64 x 1e-3 # c\nstring s \"a b\" # c\nstring K=k v\nint32 H=0x10\n")
    assert [(f.name, f.default) for f in mdef.fields] == [("x", 1e-3), ("s", "a b")]
    assert mdef.constant_values() == {"K": "k v", "H": 16}


def test_registry_errors(tmp_path):
    (tmp_path / "a_msgs" / "msg").mkdir(parents=True)
    (tmp_path / "a_msgs" / "msg" / "A.msg").write_text("b_msgs/B b\n")
    with pytest.raises(SchemaError, match="unknown message type b_msgs/msg/B"):
        SchemaRegistry([tmp_path])
    (tmp_path / "b_msgs" / "msg").mkdir(parents=True)
    (tmp_path / "b_msgs" / "msg" / "B.msg").write_text("a_msgs/A a\n")
    with pytest.raises(SchemaError, match="recursive"):
        SchemaRegistry([tmp_path])
    (tmp_path / "b_msgs" / "msg" / "B.msg").write_text("int8 x\n")
    reg = SchemaRegistry([tmp_path])
    assert reg.decode("a_msgs/A", reg.encode("a_msgs/A", {"b": {"x": -1}})) == {"b": {"x": -1}}
    with pytest.raises(SchemaError, match="defined twice"):
        SchemaRegistry([tmp_path, tmp_path / "b_msgs"])
    with pytest.raises(SchemaError, match="does not exist"):
        SchemaRegistry([tmp_path / "nope"])
    (tmp_path / "b_msgs" / "msg" / "W.msg").write_text("wstring w\n")
    with pytest.raises(msgs.MessageError, match="wstring is not supported"):
        SchemaRegistry([tmp_path]).codec("b_msgs/W")


def test_test_data_folder_exists():
    assert (DATA / "st_test_msgs" / "msg" / "Nested.msg").is_file()
