"""Where a robot's ArmaturePose payloads keep their changing numbers, learnt from one decoded payload. Pure.

A source sends the same bone names, parents, frame and parameter names every message; only the stamp
and the float64 arrays change. So once the full decoder has accepted a payload (and the gateway has
checked it against the rig), the next one whose size and every byte outside the stamp and the float
arrays are equal decodes to the same message with only those numbers replaced: any 8 bytes are a valid
float64 and the decoder checks nothing else in them. Reading the numbers straight out with `struct`
costs a fraction of the full decode of the 2 kB message (names and parameter names included); any
payload that differs anywhere else goes through the full decoder again, so nothing it would refuse is
let through. NaN and friends are the converter's to refuse, as before.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

_LE = b"\x00\x01"  # CDR little-endian encapsulation (the only one read here; others take the decoder)
_STAMP = struct.Struct("<iI")  # Header.stamp: int32 sec, uint32 nanosec, right after the 4-byte header
_STAMP_AT = 4


@dataclass(frozen=True)
class ArmatureLayout:
    size: int
    constant: tuple[tuple[int, int, bytes], ...]
    """(start, end, bytes) of everything that must stay equal: all but the stamp and the float arrays."""
    positions_at: int
    positions: struct.Struct
    orientations_at: int
    orientations: struct.Struct
    relative_to_parent: bool

    def read(self, payload: bytes) -> tuple[int, int, tuple[float, ...], tuple[float, ...]] | None:
        """(sec, nanosec, positions_mm, orientations_xyzw) if the payload has this layout, else None."""
        if len(payload) != self.size:
            return None
        for start, end, expected in self.constant:
            if payload[start:end] != expected:
                return None
        sec, nanosec = _STAMP.unpack_from(payload, _STAMP_AT)
        return (sec, nanosec, self.positions.unpack_from(payload, self.positions_at),
                self.orientations.unpack_from(payload, self.orientations_at))


def _find_once(payload: bytes, part: bytes, start: int) -> int:
    """Where `part` is in the payload after `start`, -1 unless exactly once (so surely the field itself)."""
    at = payload.find(part, start)
    if at < 0 or payload.find(part, at + 1) >= 0:
        return -1
    return at


def learn_layout(payload: bytes, msg: dict) -> ArmatureLayout | None:
    """The layout of `payload`, which the full decoder turned into `msg`; None when it cannot be pinned
    down (big-endian, no bones, a float array whose bytes occur twice): the decoder then stays in use."""
    if type(payload) is not bytes or payload[:2] != _LE or len(payload) < _STAMP_AT + _STAMP.size:
        return None
    stamp = msg["header"]["stamp"]
    if _STAMP.unpack_from(payload, _STAMP_AT) != (stamp["sec"], stamp["nanosec"]):
        return None
    variable = [(_STAMP_AT, _STAMP_AT + _STAMP.size)]
    at = variable[0][1]
    for name in ("positions_mm", "orientations_xyzw", "parameters"):
        values = np.asarray(msg[name], dtype="<f8").reshape(-1)
        if values.size == 0:
            if name == "parameters":
                continue
            return None
        found = _find_once(payload, values.tobytes(), at)
        if found < 0:
            return None
        variable.append((found, found + 8 * values.size))
        at = found + 8 * values.size
    constant, start = [], 0
    for begin, end in variable:
        if begin > start:
            constant.append((start, begin, payload[start:begin]))
        start = end
    if start < len(payload):
        constant.append((start, len(payload), payload[start:]))
    (p_at, p_end), (q_at, q_end) = variable[1], variable[2]
    layout = ArmatureLayout(len(payload), tuple(constant), p_at, struct.Struct(f"<{(p_end - p_at) // 8}d"),
                            q_at, struct.Struct(f"<{(q_end - q_at) // 8}d"), bool(msg["relative_to_parent"]))
    got = layout.read(payload)
    if got is None or list(got[2]) != np.asarray(msg["positions_mm"]).reshape(-1).tolist() \
            or list(got[3]) != np.asarray(msg["orientations_xyzw"]).reshape(-1).tolist():
        return None
    return layout
