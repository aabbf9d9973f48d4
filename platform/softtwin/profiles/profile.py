"""Typed robot profiles loaded from TOML and validated on construction.

Frame convention (every stage uses it): the robot base frame is right-handed,
x along the actuator at rest (base at the origin, tip at +x), y toward the
side the actuator bends to (its inextensible layer), z = x cross y. Planar
(2D) quantities are (x, y) in that plane. Lengths in mm, angles in rad.

Two kinds of robot share the format (`[actuator] kind`):

* `bellows` (default, `bellows-finger`): colour sensors, markers, a network to the markers and a
  spline through them (`SensorSpec`, `MarkerSpec`, `ActuatorSpec`);
* `single-chamber` (`flex-finger`): one chamber with a strain-limiting layer on y = 0, a pressure
  station (`[sensors] kind = "station"`: named scalar channels with units, `StationSensorSpec`)
  and no markers; its shape is one constant-curvature arc over the chamber (`ChamberSpec`), so
  its bones are a rigid base, segment bones tiling the chamber, and an optional rigid tip.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path

from softtwin.errors import SofttwinError
from softtwin.ids import validate_robot_id


class ProfileError(SofttwinError, ValueError):
    """A profile that is missing a field or describes an impossible robot."""


def _require(cond: bool, message: str) -> None:
    if not cond:
        raise ProfileError(message)


@dataclass(frozen=True)
class SensorSpec:
    """The sensor board: `count` sensors with the same channels, at arc lengths along the actuator."""

    kind: str
    count: int
    channels: tuple[str, ...]
    arc_s_mm: tuple[float, ...]
    range_counts: tuple[tuple[float, float], ...]

    def __post_init__(self) -> None:
        _require(self.count >= 1, "sensors.count must be >= 1")
        _require(len(self.channels) >= 1, "sensors.channels must not be empty")
        _require(len(self.arc_s_mm) == self.count, "sensors.arc_s_mm needs one position per sensor")
        _require(len(self.range_counts) == self.n_inputs,
                 f"sensors.range_counts needs {self.n_inputs} [min, max] pairs (sensor-major)")
        for lo, hi in self.range_counts:
            _require(hi > lo, f"sensor range [{lo}, {hi}] is empty")

    @property
    def n_inputs(self) -> int:
        return self.count * len(self.channels)

    @property
    def channel_names(self) -> list[str]:
        """Sensor-major names, as the 2018 network expects: s0.r, s0.g, s0.b, s0.c, s1.r, ..."""
        return [f"s{i}.{c}" for i in range(self.count) for c in self.channels]


@dataclass(frozen=True)
class StationSensorSpec:
    """A pressure station: named scalar channels (the `sensors/raw` SensorFrame's channel_names)
    with units and the physical range [min, max] each is expected in."""

    kind: str
    channels: tuple[str, ...]
    units: tuple[str, ...]
    ranges: tuple[tuple[float, float], ...]

    def __post_init__(self) -> None:
        _require(len(self.channels) >= 1, "sensors.channels must not be empty")
        _require(len(set(self.channels)) == len(self.channels), "sensors.channels must be unique")
        _require(len(self.units) == len(self.channels), "sensors.units needs one unit per channel")
        _require(len(self.ranges) == len(self.channels), "sensors.ranges needs one [min, max] pair per channel")
        for name, (lo, hi) in zip(self.channels, self.ranges):
            _require(hi > lo, f"sensor range of {name} [{lo}, {hi}] is empty")

    @property
    def count(self) -> int:
        return 1

    @property
    def n_inputs(self) -> int:
        return len(self.channels)

    @property
    def channel_names(self) -> list[str]:
        return list(self.channels)

    def index(self, channel: str) -> int:
        """Position of a channel in the frame (`pressure` -> 1)."""
        try:
            return self.channels.index(channel)
        except ValueError:
            raise ProfileError(f"no sensor channel {channel!r}; channels: {', '.join(self.channels)}") from None


@dataclass(frozen=True)
class MarkerSpec:
    count: int
    rest_s_mm: tuple[float, ...]
    fixed: tuple[int, ...] = (0,)
    dims: int = 2

    def __post_init__(self) -> None:
        _require(self.count >= 2, "markers.count must be >= 2")
        _require(len(self.rest_s_mm) == self.count, "markers.rest_s_mm needs one arc length per marker")
        _require(all(b > a for a, b in zip(self.rest_s_mm, self.rest_s_mm[1:])),
                 "markers.rest_s_mm must increase from base to tip")
        _require(all(0 <= i < self.count for i in self.fixed), "markers.fixed indices out of range")
        _require(self.dims in (2, 3), "markers.dims must be 2 or 3")


@dataclass(frozen=True)
class BoneSpec:
    name: str
    parent: int
    rest_s_mm: float
    length_mm: float
    rigid: bool = False


@dataclass(frozen=True)
class ActuatorSpec:
    """The body: a rigid base, `bellows` chambers of equal pitch, a rigid tip."""

    base_length_mm: float
    bellows: int
    bellow_pitch_mm: float
    tip_length_mm: float
    width_mm: float
    height_mm: float
    max_pressure_kpa: float
    max_bend_rad_per_bellow: float
    kind: str = "bellows"

    def __post_init__(self) -> None:
        _require(self.bellows >= 1, "actuator.bellows must be >= 1")
        for name in ("base_length_mm", "bellow_pitch_mm", "tip_length_mm", "width_mm", "height_mm",
                     "max_pressure_kpa", "max_bend_rad_per_bellow"):
            _require(getattr(self, name) > 0, f"actuator.{name} must be positive")

    @property
    def length_mm(self) -> float:
        return self.base_length_mm + self.bellows * self.bellow_pitch_mm + self.tip_length_mm


@dataclass(frozen=True)
class ChamberSpec:
    """A single-chamber actuator: a rigid base, one chamber of `chamber_length_mm` that bends as a
    constant-curvature arc (its strain-limiting layer, the neutral axis, on y = 0), a rigid tip."""

    base_length_mm: float
    chamber_length_mm: float
    tip_length_mm: float
    width_mm: float
    height_mm: float
    layer_mm: float
    max_pressure_bar: float
    max_curvature_per_mm: float
    kind: str = "single-chamber"

    def __post_init__(self) -> None:
        for name in ("chamber_length_mm", "width_mm", "height_mm", "layer_mm", "max_pressure_bar",
                     "max_curvature_per_mm"):
            _require(getattr(self, name) > 0, f"actuator.{name} must be positive")
        for name in ("base_length_mm", "tip_length_mm"):
            _require(getattr(self, name) >= 0, f"actuator.{name} must be >= 0")
        _require(self.layer_mm < self.height_mm, "actuator.layer_mm must be thinner than height_mm")

    @property
    def length_mm(self) -> float:
        return self.base_length_mm + self.chamber_length_mm + self.tip_length_mm

    @property
    def arc_start_mm(self) -> float:
        """Rest arc length where the bending chamber starts (the end of the rigid base)."""
        return self.base_length_mm

    @property
    def arc_end_mm(self) -> float:
        return self.base_length_mm + self.chamber_length_mm


@dataclass(frozen=True)
class MeshSpec:
    kind: str = "procedural"
    vertices: int = 100_000
    path: str | None = None

    def __post_init__(self) -> None:
        _require(self.kind in ("procedural", "gltf"), "mesh.kind must be procedural or gltf")
        _require(self.kind != "gltf" or bool(self.path), "mesh.path is needed for a glTF mesh")
        _require(self.vertices >= 100, "mesh.vertices must be >= 100")


@dataclass(frozen=True)
class SerialSpec:
    """The 2018 sensor board protocol: write one byte, read one `R,G,B,C` line per sensor."""

    baud: int = 9600
    request: str = "a"
    line_ending: str = "\r\n"
    timeout_s: float = 1.0
    max_count: int = 65535

    def __post_init__(self) -> None:
        _require(self.baud > 0, "serial.baud must be positive")
        _require(len(self.request.encode()) == 1, "serial.request must be one byte")
        _require(self.timeout_s > 0, "serial.timeout_s must be positive")


@dataclass(frozen=True)
class RobotProfile:
    name: str
    robot_id: str
    description: str
    sensors: SensorSpec | StationSensorSpec
    markers: MarkerSpec | None
    bones: tuple[BoneSpec, ...]
    actuator: ActuatorSpec | ChamberSpec
    mesh: MeshSpec = field(default_factory=MeshSpec)
    serial: SerialSpec = field(default_factory=SerialSpec)
    sensor_rate_hz: float = 100.0
    models: dict[str, str] = field(default_factory=dict)
    sim: dict = field(default_factory=dict, compare=False)
    """The `[sim]` table: switches and magnitudes of the virtual actuator (`softtwin.sim.profile_config`)."""
    source_path: Path | None = None
    builtin: bool = False

    def __post_init__(self) -> None:
        validate_robot_id(self.robot_id)
        _require(self.sensor_rate_hz > 0, "sensor_rate_hz must be positive")
        _require(len(self.bones) >= 1, "a profile needs at least one bone")
        names = [b.name for b in self.bones]
        _require(len(set(names)) == len(names), "bone names must be unique")
        for i, b in enumerate(self.bones):
            _require(b.parent < i and (b.parent >= 0 or i == 0),
                     f"bone {b.name}: parent must be an earlier bone (the first bone is the root, parent -1)")
            _require(0 <= b.rest_s_mm <= self.actuator.length_mm, f"bone {b.name}: rest_s_mm outside the actuator")
        if isinstance(self.actuator, ChamberSpec):
            _check_chamber_bones(self.bones, self.actuator)
        else:
            _require(isinstance(self.sensors, SensorSpec), "a bellows actuator needs colour sensors (sensors.count)")
            _require(self.markers is not None, "a bellows actuator needs [markers]")
        if self.markers is not None:
            _require(self.markers.rest_s_mm[-1] <= self.actuator.length_mm + 1e-9, "markers beyond the actuator's tip")

    def require_bellows(self, what: str) -> "RobotProfile":
        """This profile if it is a bellows robot, else a ProfileError saying `what` needs one."""
        _require(isinstance(self.actuator, ActuatorSpec),
                 f"{what} needs a bellows profile (colour sensors, markers, e.g. bellows-finger); "
                 f"{self.name} is a single-chamber robot")
        return self

    @property
    def bone_names(self) -> list[str]:
        return [b.name for b in self.bones]

    @property
    def parent_indices(self) -> list[int]:
        return [b.parent for b in self.bones]

    def model_path(self, name: str) -> Path | None:
        """A model file named in the profile: relative to the profile's folder, or to the
        working folder for a built-in profile (the installed package is not writable)."""
        rel = self.models.get(name)
        if rel is None:
            return None
        base = self.source_path.parent if self.source_path and not self.builtin else Path.cwd()
        return (base / rel).resolve()


def _check_chamber_bones(bones: tuple[BoneSpec, ...], chamber: ChamberSpec) -> None:
    """Rigid bones before the chamber (the base), non-rigid segment bones tiling it end to end in
    chain order, rigid bones at its end (the tip): what the constant-curvature armature places."""
    start, end = chamber.arc_start_mm, chamber.arc_end_mm
    segments = [b for b in bones if not b.rigid]
    _require(len(segments) >= 1, "a single-chamber profile needs at least one non-rigid segment bone")
    for b in bones:
        if b.rigid:
            _require(b.rest_s_mm <= start + 1e-9 or b.rest_s_mm >= end - 1e-9,
                     f"bone {b.name}: a rigid bone must lie on the base (<= {start} mm) or the tip (>= {end} mm)")
        else:
            _require(b.length_mm > 0, f"bone {b.name}: length_mm must be positive")
    _require(abs(segments[0].rest_s_mm - start) < 1e-6, f"bone {segments[0].name}: the first segment bone must "
             f"start where the chamber does ({start} mm)")
    for a, b in zip(segments, segments[1:]):
        _require(abs(a.rest_s_mm + a.length_mm - b.rest_s_mm) < 1e-6,
                 f"bones {a.name} and {b.name}: segment bones must tile the chamber end to end")
    last = segments[-1]
    _require(abs(last.rest_s_mm + last.length_mm - end) < 1e-6,
             f"bone {last.name}: the last segment bone must end where the chamber does ({end} mm)")


def builtin_profiles() -> list[str]:
    return sorted(p.name[:-5] for p in resources.files("softtwin.profiles").iterdir() if p.name.endswith(".toml"))


def load_profile(name_or_path: str | Path) -> RobotProfile:
    """A built-in profile by name (`bellows-finger`) or a TOML file by path."""
    path = Path(name_or_path)
    if path.suffix != ".toml":
        candidate = resources.files("softtwin.profiles") / f"{name_or_path}.toml"
        if not candidate.is_file():
            raise ProfileError(f"no profile {name_or_path!r}; built-in: {', '.join(builtin_profiles())}")
        path = Path(str(candidate))
        builtin = True
    else:
        builtin = False
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ProfileError(f"profile file {path} not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ProfileError(f"{path}: invalid TOML: {exc}") from None
    except UnicodeDecodeError:
        raise ProfileError(f"{path}: not a text file (a profile is UTF-8 TOML)") from None
    except OSError as exc:
        raise ProfileError(f"cannot read profile {path}: {exc.strerror or exc}") from None
    profile = profile_from_dict(data, path)
    return replace(profile, builtin=builtin) if builtin else profile


def profile_from_dict(data: dict, path: Path | None = None) -> RobotProfile:
    where = f"{path}: " if path else ""
    try:
        robot = data["robot"]
        sensors = _sensors(data["sensors"])
        m = data.get("markers")
        markers = None if m is None else MarkerSpec(
            count=int(m["count"]), rest_s_mm=tuple(float(v) for v in m["rest_s_mm"]),
            fixed=tuple(int(i) for i in m.get("fixed", [0])), dims=int(m.get("dims", 2)))
        bones = tuple(BoneSpec(name=b["name"], parent=int(b["parent"]), rest_s_mm=float(b["rest_s_mm"]),
                               length_mm=float(b["length_mm"]), rigid=bool(b.get("rigid", False)))
                      for b in data["bones"])
        actuator = _actuator(dict(data["actuator"]))
        mesh = MeshSpec(**data.get("mesh", {}))
        serial = SerialSpec(**data.get("serial", {}))
        return RobotProfile(name=robot["name"], robot_id=robot.get("id", robot["name"]),
                            description=robot.get("description", ""), sensors=sensors, markers=markers,
                            bones=bones, actuator=actuator, mesh=mesh, serial=serial,
                            sensor_rate_hz=float(robot.get("sensor_rate_hz", 100.0)),
                            models=dict(data.get("models", {})), sim=dict(data.get("sim", {})), source_path=path)
    except ProfileError as exc:
        raise ProfileError(f"{where}{exc}") from None
    except KeyError as exc:
        raise ProfileError(f"{where}missing field {exc.args[0]!r}") from None
    except (TypeError, ValueError, AttributeError) as exc:
        raise ProfileError(f"{where}{exc}") from None


def _sensors(s: dict) -> SensorSpec | StationSensorSpec:
    if s["kind"] == "station":
        return StationSensorSpec(kind="station", channels=tuple(str(c) for c in s["channels"]),
                                 units=tuple(str(u) for u in s["units"]),
                                 ranges=tuple((float(lo), float(hi)) for lo, hi in s["ranges"]))
    return SensorSpec(kind=s["kind"], count=int(s["count"]), channels=tuple(s["channels"]),
                      arc_s_mm=tuple(float(v) for v in s["arc_s_mm"]),
                      range_counts=tuple((float(lo), float(hi)) for lo, hi in s["range_counts"]))


def _actuator(a: dict) -> ActuatorSpec | ChamberSpec:
    kind = a.pop("kind", "bellows")
    if kind == "single-chamber":
        return ChamberSpec(**{k: float(v) for k, v in a.items()})
    _require(kind == "bellows", f"actuator.kind must be bellows or single-chamber, got {kind!r}")
    return ActuatorSpec(**{k: (int(v) if k == "bellows" else float(v)) for k, v in a.items()})
