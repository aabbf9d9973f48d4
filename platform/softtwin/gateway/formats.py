"""The headset wire format (viewers/PROTOCOL.md): JSON and binary payloads, validated. Pure.

A DTStacks subscriber has no error handling around parsing: one bad payload wedges it until the app
restarts. So every encoder here refuses (PoseError) rather than emit anything incomplete: non-finite
numbers, names and poses of different lengths, a stamp that does not fit.
"""

from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from softtwin.gateway.coords import PoseError

BIN_MAGIC = b"STP1"
BIN_HEADER = struct.Struct("<4sIIIHH")  # magic, seq, stamp_secs, stamp_nsecs, bone_count, flags
BIN_BONE_FLOATS = 7
_NS = 1_000_000_000
_U32 = 1 << 32
_DIGITS = 7  # metres to 0.1 um, quaternions to 1e-7: beyond Unity's float32


def topic(robot: str, leaf: str) -> str:
    """`softtwin/<robot>/<leaf>` (robot already validated by the caller, leaf one of the protocol's)."""
    if leaf not in ("armature", "armature/bin", "rig", "status"):
        raise ValueError(f"unknown MQTT topic leaf {leaf!r}")
    return f"softtwin/{robot}/{leaf}"


def _dumps(obj) -> bytes:
    try:
        return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()
    except ValueError as exc:  # allow_nan=False: the last guard against NaN/inf
        raise PoseError(f"payload would not be valid JSON: {exc}") from None


def _stamp(stamp_ns: int) -> tuple[int, int]:
    secs, nsecs = divmod(int(stamp_ns), _NS)
    if not 0 <= secs < _U32:
        raise PoseError(f"stamp {stamp_ns} ns does not fit unsigned 32-bit seconds")
    return secs, nsecs


def _checked(positions_m, quaternions, n_names: int, rounded: bool = True) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(positions_m, dtype=np.float64)
    q = np.asarray(quaternions, dtype=np.float64)
    if p.shape != (n_names, 3) or q.shape != (n_names, 4):
        raise PoseError(f"{n_names} names but positions {p.shape} and orientations {q.shape}")
    if n_names == 0:
        raise PoseError("no bones")
    if not (np.isfinite(p).all() and np.isfinite(q).all()):
        raise PoseError("non-finite number (NaN or inf) in the pose")
    if (np.abs(p) > 1e6).any():
        raise PoseError("position beyond 1000 km: not a pose")
    if not rounded:
        return p, q
    return np.round(p, _DIGITS) + 0.0, np.round(q, _DIGITS) + 0.0  # + 0.0: no "-0.0" on the wire


def _poses(p: np.ndarray, q: np.ndarray) -> list[dict]:
    return [{"position": {"x": a[0], "y": a[1], "z": a[2]}, "orientation": {"x": b[0], "y": b[1], "z": b[2], "w": b[3]}}
            for a, b in zip(p.tolist(), q.tolist())]


_POSE = '{"position":{"x":%.7g,"y":%.7g,"z":%.7g},"orientation":{"x":%.7g,"y":%.7g,"z":%.7g,"w":%.7g}}'


@lru_cache(maxsize=256)
def _armature_template(frame_id: str, names: tuple[str, ...]) -> str:
    """The armature JSON with %-slots for seq, stamp and the numbers; names and frame escaped by json."""
    head = (json.dumps(frame_id) + '},"name":' + json.dumps(list(names), separators=(",", ":"))).replace("%", "%%")
    return '{"header":{"seq":%d,"stamp":{"secs":%d,"nsecs":%d},"frame_id":' + head + ',"poses":[' \
        + ",".join([_POSE] * len(names)) + "]}"


def armature_json(seq: int, stamp_ns: int, frame_id: str, names, positions_m, quaternions) -> bytes:
    """`softtwin/<robot>/armature`: DTStacks-style header, names and one local pose per bone.

    Numbers with 7 significant digits (Unity parses float32): 0.1 um on a 1 m position. A template
    filled with %-formatting costs about a third of json.dumps on the nested dicts."""
    names = tuple(str(n) for n in names)
    p, q = _checked(positions_m, quaternions, len(names), rounded=False)  # %.7g rounds
    return armature_json_values(seq, stamp_ns, str(frame_id), names, np.concatenate((p, q), axis=1).ravel().tolist())


def armature_json_values(seq: int, stamp_ns: int, frame_id: str, names: tuple[str, ...], values: list[float]) -> bytes:
    """`armature_json` from flat floats (px, py, pz, qx, qy, qz, qw per bone), as `unity_local_values`
    makes them: the gateway's hot path, no array on the way. Checked here all the same: never a NaN out."""
    n = len(names)
    if len(values) != BIN_BONE_FLOATS * n:
        raise PoseError(f"{n} names but {len(values)} pose values (need {BIN_BONE_FLOATS * n})")
    if n == 0:
        raise PoseError("no bones")
    if not all(map(math.isfinite, values)):
        raise PoseError("non-finite number (NaN or inf) in the pose")
    if max(map(abs, values[0::7] + values[1::7] + values[2::7])) > 1e6:
        raise PoseError("position beyond 1000 km: not a pose")
    secs, nsecs = _stamp(stamp_ns)
    return (_armature_template(frame_id, names) % (int(seq) % _U32, secs, nsecs, *values)).encode()


def armature_binary(seq: int, stamp_ns: int, positions_m, quaternions) -> bytes:
    """`softtwin/<robot>/armature/bin`: 20-byte header + 28 bytes per bone, little-endian float32."""
    p = np.asarray(positions_m, dtype=np.float64)
    n = p.shape[0] if p.ndim == 2 else -1
    p, q = _checked(positions_m, quaternions, n)
    if n > 0xFFFF:
        raise PoseError(f"{n} bones do not fit the u16 bone count")
    body = np.concatenate((p, q), axis=1).astype("<f4")
    if not np.isfinite(body).all():
        raise PoseError("a value overflows float32")
    secs, nsecs = _stamp(stamp_ns)
    return BIN_HEADER.pack(BIN_MAGIC, int(seq) % _U32, secs, nsecs, n, 0) + body.tobytes()


@dataclass(frozen=True)
class BinaryPose:
    seq: int
    stamp_ns: int
    positions_m: np.ndarray
    quaternions: np.ndarray


def parse_binary(data: bytes) -> BinaryPose:
    """Decode an `armature/bin` payload (clients and tests); ValueError on anything malformed."""
    if len(data) < BIN_HEADER.size:
        raise ValueError(f"binary pose of {len(data)} bytes is shorter than its {BIN_HEADER.size}-byte header")
    magic, seq, secs, nsecs, n, flags = BIN_HEADER.unpack_from(data)
    if magic != BIN_MAGIC:
        raise ValueError(f"bad magic {magic!r}, expected {BIN_MAGIC!r}")
    if len(data) != BIN_HEADER.size + 4 * BIN_BONE_FLOATS * n:
        raise ValueError(f"{len(data)} bytes for {n} bones, expected {BIN_HEADER.size + 28 * n}")
    body = np.frombuffer(data, dtype="<f4", offset=BIN_HEADER.size).reshape(n, BIN_BONE_FLOATS).astype(np.float64)
    return BinaryPose(seq, secs * _NS + nsecs, body[:, :3], body[:, 3:])


def rig_json(robot: str, profile: str, names, parents, rest_positions_m, rest_quaternions, mesh: dict) -> bytes:
    """`softtwin/<robot>/rig` (retained): what a late headset needs to build its twin."""
    names = [str(n) for n in names]
    parents = [int(x) for x in parents]
    if len(parents) != len(names):
        raise PoseError(f"{len(names)} names but {len(parents)} parents")
    p, q = _checked(rest_positions_m, rest_quaternions, len(names))
    return _dumps({"robot": robot, "profile": profile, "units": "m", "coordinates": "unity-left-handed-y-up",
                   "pose_space": "parent", "name": names, "parent": parents, "rest": _poses(p, q), "mesh": mesh})


def status_json(robot: str, online: bool, gateway: str, stamp_ns: int) -> bytes:
    """`softtwin/<robot>/status` (retained; "offline" is also the connection's last-will)."""
    return _dumps({"robot": robot, "state": "online" if online else "offline", "gateway": gateway,
                   "stamp_ns": int(stamp_ns)})
