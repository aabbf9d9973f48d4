"""The streams of one robot in a recording as arrays over time (the input of a comparison).

A `MarkerTrack` is markers over time in the base frame, mm, one row per message, sorted by
stamp; a `SplineTrack` keeps each spline's sampled points. Stamps are header stamps (the
acquisition time of the source sample), the time base every stage shares.
"""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from softtwin import keys
from softtwin.compare.bins import StateTrack
from softtwin.errors import SofttwinError
from softtwin.ids import validate_robot_id
from softtwin.mcapio.records import RecordingError
from softtwin.msgs import SchemaRegistry, stamp_to_ns, type_from_encoding
from softtwin.replay.timeline import Timeline

PREDICTION_STREAMS = ("markers", "reprocessed/markers")
TRUTH_STREAMS = ("truth/markers", "footage/markers_mm")
ARMATURE_STREAMS = ("armature", "reprocessed/armature", "truth/armature")
_WANTED = {"markers", "spline", "sensors/raw", "truth/markers", "truth/state", "footage/markers_mm", "footage/markers",
           "reprocessed/markers", "reprocessed/spline", "camera/image", *ARMATURE_STREAMS}


class CompareError(SofttwinError, ValueError):
    """A comparison that cannot be made, with a message meant for a person."""


@dataclass
class MarkerTrack:
    """Markers of one stream over time: t_ns (N,), ids (K,), points_mm (N, K, 3) with NaN where missing."""

    stream: str
    t_ns: np.ndarray
    ids: np.ndarray
    points_mm: np.ndarray
    units: str = "mm"

    def __len__(self) -> int:
        return len(self.t_ns)

    @property
    def duration_s(self) -> float:
        return float((self.t_ns[-1] - self.t_ns[0]) / 1e9) if len(self.t_ns) > 1 else 0.0


@dataclass
class SplineTrack:
    stream: str
    t_ns: np.ndarray
    points_mm: list[np.ndarray]

    def __len__(self) -> int:
        return len(self.t_ns)


@dataclass
class ArmatureTrack:
    """Bone poses of one stream over time: t_ns (N,), positions_mm (N, B, 3), quaternions_xyzw (N, B, 4)."""

    stream: str
    t_ns: np.ndarray
    bone_names: list[str]
    positions_mm: np.ndarray
    quaternions_xyzw: np.ndarray

    def __len__(self) -> int:
        return len(self.t_ns)


@dataclass
class SensorTrack:
    """The raw sensor frames, kept as messages so a stage core can be run over them again."""

    messages: list[dict]


@dataclass
class RecordingTracks:
    robot: str
    markers: dict[str, MarkerTrack] = field(default_factory=dict)
    splines: dict[str, SplineTrack] = field(default_factory=dict)
    armatures: dict[str, ArmatureTrack] = field(default_factory=dict)
    sensors: SensorTrack | None = None
    state: StateTrack | None = None
    """The virtual actuator's `truth/state` (contact, load, bend), None for a real rig."""
    camera_frames: int = 0
    footage_px_frames: int = 0
    skipped: Counter = field(default_factory=Counter)
    session: dict[str, str] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)


def robots_in(topics: list[str]) -> list[str]:
    out = set()
    for t in topics:
        parsed = keys.parse_data_key(t)
        if parsed is not None:
            out.add(parsed[0])
    return sorted(out)


def _points(msg: dict) -> np.ndarray:
    dims = int(msg["dims"])
    if dims not in (2, 3):
        raise ValueError(f"dims {dims}")
    p = np.asarray(msg["positions"], dtype=np.float64).reshape(-1, dims)
    if dims == 2:
        p = np.column_stack([p, np.zeros(len(p))])
    return p


def marker_track(stream: str, stamps: list[int], id_lists: list[np.ndarray], point_lists: list[np.ndarray],
                 units: str = "mm") -> MarkerTrack:
    """Stack per-message markers into one track; ids are the union, missing markers are NaN."""
    order = np.argsort(np.asarray(stamps, dtype=np.int64), kind="stable")
    all_ids = np.unique(np.concatenate(id_lists)) if id_lists else np.zeros(0, dtype=np.int64)
    column = {int(i): c for c, i in enumerate(all_ids)}
    pts = np.full((len(stamps), len(all_ids), 3), np.nan)
    for row, k in enumerate(order):
        cols = [column[int(i)] for i in id_lists[k]]
        pts[row, cols] = point_lists[k]
    return MarkerTrack(stream, np.asarray(stamps, dtype=np.int64)[order], all_ids.astype(np.int64), pts, units)


def load_tracks(sources: list[Path], robot: str | None = None, keep_sensors: bool = False,
                progress: bool = False) -> RecordingTracks:
    """Read the comparison streams of one robot; malformed messages are counted, not fatal."""
    try:
        timeline = Timeline(list(sources), include=("softtwin/**",))
    except RecordingError as exc:
        raise CompareError(str(exc)) from None
    except Exception as exc:
        raise CompareError(f"{', '.join(map(str, sources))}: not a readable MCAP recording "
                           f"({type(exc).__name__})") from None
    try:
        robots = robots_in(timeline.topics())
        if robot is None:
            if not robots:
                raise CompareError("no softtwin streams in this recording")
            if len(robots) > 1:
                raise CompareError(f"several robots in this recording ({', '.join(robots)}): choose one with --robot")
            robot = robots[0]
        validate_robot_id(robot)
        if robot not in robots:
            raise CompareError(f"robot {robot!r} is not in this recording (robots: {', '.join(robots) or 'none'})")
        out = RecordingTracks(robot=robot, session=timeline.session_metadata(),
                              attachments={name: data for name, _media, data in timeline.attachments()})
        registry = SchemaRegistry.default()
        raw: dict[str, tuple[list, list, list, str]] = {}
        splines: dict[str, tuple[list, list]] = {}
        armatures: dict[str, tuple[list, list, list, list]] = {}
        sensors: list[dict] = []
        states: list[tuple[int, list[str], np.ndarray]] = []
        bar = tqdm(total=timeline.message_count, unit="msg", desc="compare: reading", leave=False,
                   disable=not progress, mininterval=0.5)
        try:
            for sample in timeline.samples():
                bar.update(1)
                parsed = keys.parse_data_key(sample.key)
                if parsed is None or parsed[0] != robot or parsed[1] not in _WANTED:
                    continue
                stream = parsed[1]
                if stream == "camera/image":
                    out.camera_frames += 1
                    continue
                try:
                    msg = registry.decode(type_from_encoding(sample.encoding), sample.payload)
                    stamp = stamp_to_ns(msg["header"]["stamp"])
                    if stream == "sensors/raw":
                        if keep_sensors:
                            sensors.append(msg)
                    elif stream == "truth/state":
                        names = [str(n) for n in msg["channel_names"]]
                        values = np.asarray(msg["values"], dtype=np.float64)
                        if len(values) != len(names) or (states and names != states[0][1]):
                            raise ValueError("state channels changed")
                        states.append((stamp, names, values))
                    elif stream.endswith("spline"):
                        dims = int(msg["dims"])
                        p = np.asarray(msg["points_mm"], dtype=np.float64).reshape(-1, dims)
                        if dims == 2:
                            p = np.column_stack([p, np.zeros(len(p))])
                        entry = splines.setdefault(stream, ([], []))
                        entry[0].append(stamp)
                        entry[1].append(p)
                    elif stream in ARMATURE_STREAMS:
                        names = list(msg["bone_names"])
                        pos = np.asarray(msg["positions_mm"], dtype=np.float64).reshape(len(names), 3)
                        quat = np.asarray(msg["orientations_xyzw"], dtype=np.float64).reshape(len(names), 4)
                        entry = armatures.setdefault(stream, ([], names, [], []))
                        if names != entry[1]:
                            raise ValueError("bones changed")
                        entry[0].append(stamp)
                        entry[2].append(pos)
                        entry[3].append(quat)
                    elif stream == "footage/markers":
                        out.footage_px_frames += 1
                    else:
                        pts = _points(msg)
                        ids = np.asarray(msg["ids"], dtype=np.int64)
                        if len(ids) != len(pts):
                            ids = np.arange(len(pts))
                        units = str(msg.get("units", "mm"))
                        if units != "mm":
                            raise ValueError(f"units {units!r}")
                        entry = raw.setdefault(stream, ([], [], [], units))
                        entry[0].append(stamp)
                        entry[1].append(ids)
                        entry[2].append(pts)
                except Exception:
                    out.skipped[f"undecodable {stream}"] += 1
        finally:
            bar.close()
        for stream, (stamps, ids, pts, units) in raw.items():
            out.markers[stream] = marker_track(stream, stamps, ids, pts, units)
        for stream, (stamps, pts) in splines.items():
            order = np.argsort(np.asarray(stamps, dtype=np.int64), kind="stable")
            out.splines[stream] = SplineTrack(stream, np.asarray(stamps, dtype=np.int64)[order],
                                              [pts[k] for k in order])
        for stream, (stamps, names, pos, quat) in armatures.items():
            order = np.argsort(np.asarray(stamps, dtype=np.int64), kind="stable")
            out.armatures[stream] = ArmatureTrack(stream, np.asarray(stamps, dtype=np.int64)[order], names,
                                                  np.stack(pos)[order], np.stack(quat)[order])
        if keep_sensors:
            out.sensors = SensorTrack(sensors)
        if states:
            states.sort(key=lambda r: r[0])
            out.state = StateTrack(np.array([r[0] for r in states], dtype=np.int64), states[0][1],
                                   np.stack([r[2] for r in states]))
        return out
    finally:
        timeline.close()


def session_pipeline(tracks: RecordingTracks) -> dict:
    try:
        p = json.loads(tracks.session.get("pipeline", "{}"))
    except ValueError:
        return {}
    return p if isinstance(p, dict) else {}
