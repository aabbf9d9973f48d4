"""The stream table and the key builders: the one source of truth for Zenoh keys.

Data keys are `softtwin/<robot>/<stream>`; control queryables live under
`softtwin/@ctl/<service>/<verb>`, status under `softtwin/@status/<service>` and the
liveliness tokens of robot ids in use under `softtwin/@robot/<robot>/<holder>`,
whose `@` chunks are never matched by `softtwin/**`, so a recorder of
`softtwin/**` records data and not its own control traffic.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from softtwin.ids import validate_robot_id

ROOT = "softtwin"
ALL_DATA = f"{ROOT}/**"

_STREAM_NAME = re.compile(r"[a-z0-9_]+(/[a-z0-9_]+)*")
_SERVICE_NAME = re.compile(r"[a-z0-9_-]{1,64}")


@dataclass(frozen=True)
class Stream:
    """One row of the stream table."""

    name: str
    type_name: str
    rate_hz: float
    recorded: bool = True
    latched: bool = False
    doc: str = ""


STREAMS: tuple[Stream, ...] = (
    Stream("sensors/raw", "softtwin_msgs/msg/SensorFrame", 100.0, doc="raw counts from the sensor board"),
    Stream("markers", "softtwin_msgs/msg/MarkerSet", 100.0, doc="markers predicted by the network"),
    Stream("spline", "softtwin_msgs/msg/Spline", 100.0, doc="arc-length spline through the markers"),
    Stream("armature", "softtwin_msgs/msg/ArmaturePose", 100.0, doc="bone poses of the armature"),
    Stream("mesh", "softtwin_msgs/msg/MeshVertices", 30.0, doc="skinned mesh vertices"),
    Stream("mesh/topology", "softtwin_msgs/msg/MeshTopology", 0.0, latched=True, doc="triangles and rest pose"),
    Stream("camera/image", "sensor_msgs/msg/CompressedImage", 30.0, doc="camera frames (JPEG)"),
    Stream("truth/markers", "softtwin_msgs/msg/MarkerSet", 100.0, doc="markers extracted from footage or simulation"),
    Stream("truth/armature", "softtwin_msgs/msg/ArmaturePose", 100.0, doc="bone poses of the virtual actuator"),
    Stream("truth/state", "softtwin_msgs/msg/SensorFrame", 100.0,
           doc="the virtual actuator's hidden state: contact force, external load, bend, sensor temperature"),
    Stream("footage/markers", "softtwin_msgs/msg/MarkerSet", 30.0, doc="markers extracted from camera frames (px)"),
    Stream("camera/radius", "softtwin_msgs/msg/Curvature", 30.0, doc="radius of curvature measured in camera frames"),
    Stream("radius", "softtwin_msgs/msg/Curvature", 10.0, doc="radius of curvature predicted by a learned state model"),
    Stream("truth/radius", "softtwin_msgs/msg/Curvature", 10.0, doc="radius of curvature of the emulated actuator"),
    Stream("footage/markers_mm", "softtwin_msgs/msg/MarkerSet", 30.0,
           doc="markers from camera frames on the bending plane (base frame, mm, dims 3, profile ids)"),
    Stream("viz/markers", "visualization_msgs/msg/MarkerArray", 30.0,
           doc="the twin for Foxglove and RViz: decimated mesh, markers per source, spline, bones (m)"),
    Stream("viz/tf", "tf2_msgs/msg/TFMessage", 30.0,
           doc="one frame per bone, parent-relative, under <robot>/base_link (m)"),
    Stream("actuator/setpoint", "softtwin_msgs/msg/SensorFrame", 1.0,
           doc="set points commanded to the actuator board (configuration index, P pressure, A obstacle angle)"),
)
DIAG_TYPE = "softtwin_msgs/msg/StageDiagnostics"

_BY_NAME = {s.name: s for s in STREAMS}


class InvalidKey(ValueError):
    """A stream, stage or service name that is not in the table or not well formed."""


def stream(name: str) -> Stream:
    """The table row of a data stream; diagnostics streams `diag/<stage>` are built on demand."""
    if name in _BY_NAME:
        return _BY_NAME[name]
    if name.startswith("diag/") and _SERVICE_NAME.fullmatch(name[5:]):
        return Stream(name, DIAG_TYPE, 1.0, doc=f"counters of stage {name[5:]}")
    raise InvalidKey(f"unknown stream {name!r}; known: {', '.join(sorted(_BY_NAME))}, diag/<stage>")


def data_key(robot: str, stream_name: str) -> str:
    """`softtwin/<robot>/<stream>` for a validated robot id and a stream of the table."""
    validate_robot_id(robot)
    stream(stream_name)
    return f"{ROOT}/{robot}/{stream_name}"


def custom_data_key(robot: str, stream_name: str) -> str:
    """A data key for a stream outside the table (tests, user extensions), name checked."""
    validate_robot_id(robot)
    if not _STREAM_NAME.fullmatch(stream_name):
        raise InvalidKey(f"invalid stream name {stream_name!r}: use [a-z0-9_] chunks separated by '/'")
    return f"{ROOT}/{robot}/{stream_name}"


REPROCESSED = "reprocessed"


def reprocessed_key(robot: str, stream_name: str) -> str:
    """`softtwin/<robot>/reprocessed/<stream>`: a stream of the table recomputed offline by
    `softtwin reprocess`, written beside the original stream without colliding with it."""
    validate_robot_id(robot)
    row = stream(stream_name)
    if row.type_name == DIAG_TYPE:
        raise InvalidKey(f"diagnostics stream {stream_name!r} is not reprocessed")
    return f"{ROOT}/{robot}/{REPROCESSED}/{stream_name}"


def diag_key(robot: str, stage: str) -> str:
    return data_key(robot, f"diag/{_service(stage)}")


def robot_keys(robot: str) -> str:
    """All data keys of one robot."""
    validate_robot_id(robot)
    return f"{ROOT}/{robot}/**"


def control_key(service: str, verb: str) -> str:
    """`softtwin/@ctl/<service>/<verb>`: a control queryable."""
    return f"{ROOT}/@ctl/{_service(service)}/{_service(verb)}"


def status_key(service: str) -> str:
    """`softtwin/@status/<service>`: live status of a service (not data, never recorded by default)."""
    return f"{ROOT}/@status/{_service(service)}"


def robot_claim_key(robot: str, holder: str = "*") -> str:
    """`softtwin/@robot/<robot>/<holder>`: the liveliness token of the one process that sources a robot."""
    return f"{ROOT}/@robot/{validate_robot_id(robot)}/{holder if holder == '*' else _service(holder)}"


def parse_data_key(key: str) -> tuple[str, str] | None:
    """(robot, stream) for a softtwin data key, None for anything else."""
    parts = key.split("/", 2)
    if len(parts) != 3 or parts[0] != ROOT or parts[1].startswith("@"):
        return None
    return parts[1], parts[2]


def _service(name: str) -> str:
    if not isinstance(name, str) or not _SERVICE_NAME.fullmatch(name):
        raise InvalidKey(f"invalid service/verb/stage name {name!r}: use 1-64 characters of [a-z0-9_-]")
    return name
