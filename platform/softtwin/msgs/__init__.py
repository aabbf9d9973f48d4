"""Message schemas and the CDR codec: the single source of truth for every payload.

The types are the ``.msg`` files under ``softtwin/schemas`` (``softtwin_msgs`` plus vendored
standard ROS 2 types), parsed at run time; nothing is duplicated in Python.

    from softtwin import msgs
    reg = msgs.SchemaRegistry.default()
    data = reg.encode(msgs.MARKER_SET, {"header": msgs.header(t_ns, "base"), "dims": 3, ...})
    msg = reg.decode(msgs.MARKER_SET, data)          # dict, arrays as numpy
    reg.schema_text(msgs.MARKER_SET)                 # MCAP ros2msg schema
    msgs.zenoh_encoding(msgs.MARKER_SET)             # "application/cdr;softtwin_msgs/msg/MarkerSet"
"""

from .cdr import MessageCodec
from .errors import DecodeError, MessageError, SchemaError
from .idl import MessageDef, normalize_type_name
from .registry import CDR_ENCODING_PREFIX, SchemaRegistry, schemas_root, type_from_encoding, zenoh_encoding
from .stamps import header, header_ns, stamp_from_ns, stamp_to_ns

# Type names (the definitions themselves live in the .msg files).
SENSOR_FRAME = "softtwin_msgs/msg/SensorFrame"
MARKER_SET = "softtwin_msgs/msg/MarkerSet"
SPLINE = "softtwin_msgs/msg/Spline"
ARMATURE_POSE = "softtwin_msgs/msg/ArmaturePose"
MESH_VERTICES = "softtwin_msgs/msg/MeshVertices"
MESH_TOPOLOGY = "softtwin_msgs/msg/MeshTopology"
STAGE_DIAGNOSTICS = "softtwin_msgs/msg/StageDiagnostics"
CURVATURE = "softtwin_msgs/msg/Curvature"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
HEADER = "std_msgs/msg/Header"
TIME = "builtin_interfaces/msg/Time"
# Standard visualisation types of the viz stage (Foxglove's and RViz's 3D panels draw them).
MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
MARKER = "visualization_msgs/msg/Marker"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"

__all__ = [
    "ARMATURE_POSE", "CDR_ENCODING_PREFIX", "COMPRESSED_IMAGE", "CURVATURE", "DecodeError", "HEADER",
    "MARKER", "MARKER_ARRAY", "MARKER_SET", "MESH_TOPOLOGY", "MESH_VERTICES",
    "MessageCodec", "MessageDef", "MessageError",
    "SENSOR_FRAME", "SPLINE", "STAGE_DIAGNOSTICS", "SchemaError", "SchemaRegistry", "TF_MESSAGE", "TIME",
    "header", "header_ns", "normalize_type_name", "schemas_root", "stamp_from_ns", "stamp_to_ns",
    "type_from_encoding", "zenoh_encoding",
]
