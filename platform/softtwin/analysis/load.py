"""A pressure-station session read from MCAP into arrays: the input of `softtwin analyze`.

Streams of one robot (issue 6 wire format): `sensors/raw` (SensorFrame with the channels
board_time, pressure, strain, valve_duty, reference), `camera/radius` (Curvature from the camera
stage), and when present `truth/radius` (the emulated plant) and `radius` (a learned model).
Everything is sorted by header stamp (the host time of the sample request, shared by every
modality of one sample). Camera frames themselves are not read.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from softtwin import keys
from softtwin.errors import SofttwinError
from softtwin.ids import validate_robot_id
from softtwin.mcapio.records import RecordingError
from softtwin.msgs import SchemaRegistry, stamp_to_ns, type_from_encoding
from softtwin.replay.timeline import Timeline

SENSOR_CHANNELS = ("pressure", "strain")
"""Channels a station session must have; valve_duty and reference are read when present."""
OPTIONAL_CHANNELS = ("valve_duty", "reference", "board_time")
CURVATURE_STREAMS = {"camera/radius": "camera", "truth/radius": "truth", "radius": "model"}
MIN_SAMPLES = 10


class AnalysisError(SofttwinError, ValueError):
    """A recording that cannot be analysed, with a message meant for a person."""


@dataclass
class CurvatureSeries:
    """Curvature messages over time: status codes as in softtwin_msgs/Curvature."""

    stream: str
    t_ns: np.ndarray
    status: np.ndarray
    curvature_per_mm: np.ndarray
    radius_mm: np.ndarray
    sources: tuple[str, ...] = ()

    def __len__(self) -> int:
        return len(self.t_ns)


@dataclass
class SessionData:
    robot: str
    t_ns: np.ndarray
    """Stamps of the sensor samples (sorted)."""
    channels: dict[str, np.ndarray]
    """pressure (bar), strain (V) and, when recorded, valve_duty, reference (bar), board_time (s)."""
    units: dict[str, str]
    sample_index: np.ndarray
    curvature: dict[str, CurvatureSeries] = field(default_factory=dict)
    """"camera", "truth", "model" -> series (only those recorded)."""
    camera_frames: int = 0
    skipped: Counter = field(default_factory=Counter)
    session: dict[str, str] = field(default_factory=dict)

    @property
    def duration_s(self) -> float:
        return float(self.t_ns[-1] - self.t_ns[0]) / 1e9 if len(self.t_ns) > 1 else 0.0


def _open(sources: list[Path]):
    for src in sources:
        if not Path(src).exists():
            raise AnalysisError(f"{src}: no such file")
        if Path(src).is_dir() and not any(Path(src).glob("*.mcap")):
            raise AnalysisError(f"{src}: a folder without .mcap files")
    try:
        return Timeline(list(sources), include=("softtwin/**",))
    except RecordingError as exc:
        raise AnalysisError(str(exc)) from None
    except Exception as exc:
        raise AnalysisError(f"{', '.join(map(str, sources))}: not a readable MCAP recording "
                            f"({type(exc).__name__})") from None


def _pick_robot(topics: list[str], robot: str | None) -> str:
    robots = sorted({p[0] for p in map(keys.parse_data_key, topics) if p is not None and p[1] == "sensors/raw"})
    if robot is None:
        if not robots:
            raise AnalysisError("no sensors/raw stream in this recording: not a pressure-station session")
        if len(robots) > 1:
            raise AnalysisError(f"several robots in this recording ({', '.join(robots)}): choose one with --robot")
        return robots[0]
    try:
        validate_robot_id(robot)
    except ValueError as exc:
        raise AnalysisError(str(exc)) from None
    if robot not in robots:
        raise AnalysisError(f"robot {robot!r} has no sensors/raw in this recording "
                            f"(robots: {', '.join(robots) or 'none'})")
    return robot


def load_session(sources: list[Path], robot: str | None = None) -> SessionData:
    """Read one robot's station session; malformed messages are counted in `skipped`, not fatal."""
    timeline = _open(sources)
    try:
        robot = _pick_robot(timeline.topics(), robot)
        registry = SchemaRegistry.default()
        rows: list[tuple[int, int, dict[str, float]]] = []
        units: dict[str, str] = {}
        curv: dict[str, list[tuple[int, int, float, float, str]]] = {}
        skipped: Counter = Counter()
        frames = 0
        for sample in timeline.samples():
            parsed = keys.parse_data_key(sample.key)
            if parsed is None or parsed[0] != robot:
                continue
            stream = parsed[1]
            if stream == "camera/image":
                frames += 1
                continue
            if stream != "sensors/raw" and stream not in CURVATURE_STREAMS:
                continue
            try:
                msg = registry.decode(type_from_encoding(sample.encoding), sample.payload)
                stamp = stamp_to_ns(msg["header"]["stamp"])
                if stream == "sensors/raw":
                    names = [str(n) for n in msg["channel_names"]]
                    values = np.asarray(msg["values"], dtype=np.float64)
                    if len(values) != len(names):
                        raise ValueError("channel count")
                    row = dict(zip(names, values.tolist()))
                    if any(c not in row for c in SENSOR_CHANNELS):
                        skipped["sensors/raw without pressure and strain"] += 1
                        continue
                    if not units:
                        units = dict(zip(names, (str(u) for u in msg["units"])))
                    rows.append((stamp, int(msg["sample_index"]), row))
                else:
                    curv.setdefault(CURVATURE_STREAMS[stream], []).append(
                        (stamp, int(msg["status"]), float(msg["curvature_per_mm"]), float(msg["radius_mm"]),
                         str(msg.get("source", ""))))
            except Exception:
                skipped[f"undecodable {stream}"] += 1
        session = timeline.session_metadata()
    finally:
        timeline.close()
    if len(rows) < MIN_SAMPLES:
        raise AnalysisError(f"robot {robot}: {len(rows)} usable sensors/raw samples (at least {MIN_SAMPLES} needed)"
                            + (f"; skipped: {dict(skipped)}" if skipped else ""))
    rows.sort(key=lambda r: r[0])
    channels = {c: np.array([r[2].get(c, np.nan) for r in rows]) for c in SENSOR_CHANNELS + OPTIONAL_CHANNELS
                if c in SENSOR_CHANNELS or any(c in r[2] for r in rows)}
    data = SessionData(robot=robot, t_ns=np.array([r[0] for r in rows], dtype=np.int64), channels=channels,
                       units={c: units.get(c, "") for c in channels},
                       sample_index=np.array([r[1] for r in rows], dtype=np.int64), camera_frames=frames,
                       skipped=skipped, session=session)
    for name, items in curv.items():
        items.sort(key=lambda r: r[0])
        data.curvature[name] = CurvatureSeries(
            stream=next(s for s, n in CURVATURE_STREAMS.items() if n == name),
            t_ns=np.array([r[0] for r in items], dtype=np.int64),
            status=np.array([r[1] for r in items], dtype=np.uint8),
            curvature_per_mm=np.array([r[2] for r in items]), radius_mm=np.array([r[3] for r in items]),
            sources=tuple(sorted({r[4] for r in items})))
    return data
