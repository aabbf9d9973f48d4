"""builtin_interfaces/Time and std_msgs/Header helpers."""

from __future__ import annotations

from typing import Any

_NS = 1_000_000_000


def stamp_from_ns(t_ns: int) -> dict:
    """Nanoseconds since the epoch -> ``{"sec", "nanosec"}`` (nanosec in [0, 1e9), as ROS 2)."""
    sec, nanosec = divmod(int(t_ns), _NS)
    return {"sec": sec, "nanosec": nanosec}


def stamp_to_ns(stamp: Any) -> int:
    """``{"sec", "nanosec"}`` (or an object with those attributes) -> nanoseconds."""
    if isinstance(stamp, dict):
        return int(stamp.get("sec", 0)) * _NS + int(stamp.get("nanosec", 0))
    return int(stamp.sec) * _NS + int(stamp.nanosec)


def header(t_ns: int, frame_id: str = "") -> dict:
    """A std_msgs/Header dict stamped ``t_ns``."""
    return {"stamp": stamp_from_ns(t_ns), "frame_id": frame_id}


def header_ns(msg: dict) -> int:
    """The header stamp of a decoded message, in nanoseconds."""
    return stamp_to_ns(msg["header"]["stamp"])
