"""The viz stage core: the twin in ROS 2's standard visualisation types, for Foxglove and RViz.

    armature (drives, rate-limited in sensor time) --+
    mesh, mesh/topology, markers, truth/markers,      +--> viz/markers  visualization_msgs/MarkerArray
    footage/markers_mm, spline (latest of each) ------+--> viz/tf       tf2_msgs/TFMessage

Both viewers open a softtwin MCAP but draw only standard types in their 3D panels, so this stage
re-expresses what the other stages publish: the skinned mesh as one TRIANGLE_LIST decimated on the
rest pose (`softtwin.viz.decimate`), each marker source as a SPHERE_LIST of its own colour, the
spline as a LINE_STRIP, each bone as an ARROW, and one tf frame per bone relative to its parent,
the roots under the fixed `<robot>/base_link`. ROS units: metres, quaternions (x, y, z, w).

Every MarkerArray starts with DELETEALL and then holds the whole twin, so a viewer that seeks
(or joins late) draws exactly the latest message, and a source that stopped disappears. A side
input older than `max_age_s` (sensor time) than the armature is left out for the same reason.
Points are rounded to multiples of 2^-17 m (7.6 um): their float64 mantissas then end in zeros,
which the recorder's zstd compresses away.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np

from softtwin import msgs
from softtwin.errors import ConfigError
from softtwin.ids import validate_robot_id
from softtwin.msgs import SchemaRegistry, stamp_to_ns
from softtwin.viz.decimate import Decimation, decimate
from softtwin.viz.frames import HierarchyError, to_base, to_parent_relative, topological_order

DRIVER = "armature"
MARKER_SOURCES = {  # stream -> (namespace, RGBA): the Rerun view's colours
    "markers": ("markers/predicted", (1.0, 0.55, 0.0, 1.0)),
    "truth/markers": ("markers/truth", (0.16, 0.78, 0.31, 1.0)),
    "footage/markers_mm": ("markers/footage", (1.0, 0.24, 0.78, 1.0)),
}
SIDE_INPUTS = (*MARKER_SOURCES, "spline", "mesh", "mesh/topology")
OUTPUTS = ("viz/markers", "viz/tf")
SPLINE_RGBA = (0.31, 0.63, 1.0, 1.0)
BONE_RGBA = (0.9, 0.9, 0.9, 1.0)
MESH_RGB = (0.78, 0.67, 0.59)
MAX_BONES = 256
_QUANTUM = float(2 ** 17)
_MARKER = SchemaRegistry.default().constants(msgs.MARKER)


def _rgba(c) -> dict:
    return {"r": float(c[0]), "g": float(c[1]), "b": float(c[2]), "a": float(c[3])}


def _metres(points_mm: np.ndarray) -> np.ndarray:
    return np.round(points_mm * (0.001 * _QUANTUM)) / _QUANTUM


def _points3(values, dims: int) -> np.ndarray | None:
    """(N, 3) float64 from a flat row-major array of 2-D or 3-D points (z = 0 in the bending plane)."""
    a = np.asarray(values, dtype=np.float64).ravel()
    if dims not in (2, 3) or a.size % dims or not np.isfinite(a).all():
        return None
    a = a.reshape(-1, dims)
    return a if dims == 3 else np.concatenate((a, np.zeros((a.shape[0], 1))), axis=1)


@dataclass(frozen=True)
class VizConfig:
    """`robot` names the frames (`<robot>/base_link`, `<robot>/<bone>`); sizes are what a viewer draws."""

    robot: str
    rate_hz: float = 30.0
    """The viewer rate (that of `view --live` and of the mesh), in sensor time; the latest pose wins."""
    mesh_max_triangles: int = 1000
    max_age_s: float = 1.0
    marker_diameter_mm: float = 3.0
    line_width_mm: float = 1.0
    bone_width_mm: float = 2.0
    mesh_alpha: float = 0.45
    """Translucent, so that the markers, spline and bones inside the mesh stay visible."""

    def __post_init__(self) -> None:
        validate_robot_id(self.robot)
        if not self.rate_hz > 0:
            raise ConfigError(f"viz rate must be positive, got {self.rate_hz}")
        if self.mesh_max_triangles < 1:
            raise ConfigError("the decimated mesh needs at least one triangle")
        if not self.max_age_s > 0:
            raise ConfigError("max_age_s must be positive")
        for name in ("marker_diameter_mm", "line_width_mm", "bone_width_mm"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be positive")
        if not 0 < self.mesh_alpha <= 1:
            raise ConfigError("mesh_alpha must be in (0, 1]")

    @property
    def base_frame(self) -> str:
        return f"{self.robot}/base_link"

    def bone_frame(self, bone: str) -> str:
        return f"{self.robot}/{bone}"


class VizCore:
    """`feed(stream, message)` keeps the latest of each side input; `step(armature)` returns
    ``{"viz/markers": MarkerArray, "viz/tf": TFMessage}`` at most `rate_hz` in sensor time, else None.

    Bad input is counted, never raised: `rejected` armatures, `skipped` by the rate limit, and
    `ignored[stream]` side messages that cannot be drawn (wrong sizes, NaN, pixels, no topology).
    """

    outputs = OUTPUTS
    side_inputs = SIDE_INPUTS

    def __init__(self, bone_lengths_mm: dict[str, float], config: VizConfig) -> None:
        self.config = config
        self._lengths = dict(bone_lengths_mm)
        self._period_ns = int(1e9 / config.rate_hz)
        self._max_age_ns = int(config.max_age_s * 1e9)
        self._last_ns: int | None = None
        self._latest: dict[str, tuple[int, np.ndarray]] = {}
        self._decimation: Decimation | None = None
        self._topology: tuple[str, int] | None = None
        self._mesh: tuple[int, str, np.ndarray] | None = None
        self._hierarchy: dict[tuple, tuple[np.ndarray, np.ndarray, list[float]]] = {}
        self.rejected = 0
        self.skipped = 0
        self.ignored: Counter[str] = Counter()
        c = config
        self._mesh_rgba = _rgba((*MESH_RGB, c.mesh_alpha))
        d = c.marker_diameter_mm * 1e-3
        self._sphere = {"x": d, "y": d, "z": d}
        self._line = {"x": c.line_width_mm * 1e-3, "y": 0.0, "z": 0.0}

    @classmethod
    def from_profile(cls, profile, config: VizConfig) -> "VizCore":
        return cls({b.name: float(b.length_mm) for b in profile.bones}, config)

    @property
    def decimation(self) -> Decimation | None:
        return self._decimation

    @property
    def outcome_counts(self) -> dict:
        """What the run summaries print beside the node's counters."""
        return {"skipped_rate_limit": self.skipped, "rejected": self.rejected, "ignored": dict(self.ignored)}

    # -- side inputs ---------------------------------------------------------------------
    def feed(self, stream: str, message: dict) -> None:
        try:
            ok = self._feed(stream, message)
        except (AttributeError, KeyError, TypeError, ValueError):
            ok = False
        if not ok:
            self.ignored[stream] += 1

    def _feed(self, stream: str, message: dict) -> bool:
        t_ns = stamp_to_ns(message["header"]["stamp"])
        if stream == "mesh/topology":
            return self._set_topology(message)
        if stream == "mesh":
            pos = np.asarray(message["positions_mm"])
            n = int(message["vertex_count"])
            if pos.size != 3 * n:
                return False
            self._mesh = (t_ns, str(message["mesh_id"]), pos.reshape(n, 3))
            return True
        if stream in MARKER_SOURCES:
            if message["units"] != "mm":
                return False
            points = _points3(message["positions"], int(message["dims"]))
        elif stream == "spline":
            points = _points3(message["points_mm"], int(message["dims"]))
        else:
            return False
        if points is None:
            return False
        self._latest[stream] = (t_ns, _metres(points))
        return True

    def _set_topology(self, message: dict) -> bool:
        n = int(message["vertex_count"])
        rest = np.asarray(message["rest_positions_mm"], dtype=np.float64)
        tri = np.asarray(message["triangle_indices"])
        if rest.size != 3 * n or tri.size % 3 or not tri.size or not np.isfinite(rest).all():
            return False
        key = (str(message["mesh_id"]), n)
        if key == self._topology:
            return True
        self._decimation = decimate(rest.reshape(n, 3), tri.reshape(-1, 3), self.config.mesh_max_triangles)
        self._topology = key
        return True

    # -- the driving input -----------------------------------------------------------------
    def step(self, message: dict) -> dict | None:
        try:
            t_ns = stamp_to_ns(message["header"]["stamp"])
        except (AttributeError, KeyError, TypeError, ValueError):
            self.rejected += 1
            return None
        if self._last_ns is not None and 0 <= t_ns - self._last_ns < self._period_ns:
            self.skipped += 1
            return None
        try:
            pose = self._pose(message)
        except (AttributeError, KeyError, TypeError, ValueError):
            pose = None
        if pose is None:
            self.rejected += 1
            return None
        self._last_ns = t_ns
        stamp, names, parents, lengths, base_p, base_q, local_p, local_q = pose
        header = {"stamp": stamp, "frame_id": self.config.base_frame}
        markers = [{"header": header, "action": _MARKER["DELETEALL"]}]
        mesh = self._mesh_marker(header, t_ns)
        if mesh is not None:
            markers.append(mesh)
        for stream, (ns, rgba) in MARKER_SOURCES.items():
            points = self._fresh(stream, t_ns)
            if points is not None:
                markers.append(self._marker(header, ns, 0, "SPHERE_LIST", _rgba(rgba), self._sphere, points))
        spline = self._fresh("spline", t_ns)
        if spline is not None and spline.shape[0] >= 2:
            markers.append(self._marker(header, "spline", 0, "LINE_STRIP", _rgba(SPLINE_RGBA), self._line, spline))
        markers.extend(self._bone_arrows(header, parents, lengths, base_p, base_q))
        return {"viz/markers": {"markers": markers}, "viz/tf": {"transforms": self._transforms(
            stamp, names, parents, local_p, local_q)}}

    def _pose(self, message: dict):
        names = [str(n) for n in message["bone_names"]]
        n = len(names)
        parents = np.asarray(message["parent_indices"], dtype=np.int64).ravel()
        p = np.asarray(message["positions_mm"], dtype=np.float64).ravel()
        q = np.asarray(message["orientations_xyzw"], dtype=np.float64).ravel()
        if not 0 < n <= MAX_BONES or parents.size != n or p.size != 3 * n or q.size != 4 * n:
            return None
        if not (np.isfinite(p).all() and np.isfinite(q).all()):
            return None
        p, q = p.reshape(n, 3) * 1e-3, q.reshape(n, 4)
        norm = np.sqrt((q * q).sum(axis=1))
        if (np.abs(norm - 1.0) > 1e-3).any():
            return None
        q = q / norm[:, None]
        hierarchy = self._hierarchy_of(names, parents)
        if hierarchy is None:
            return None
        order, parents, lengths = hierarchy
        if message["relative_to_parent"]:
            local_p, local_q = p, q
            p, q = to_base(p, q, parents, order)
        else:
            local_p, local_q = to_parent_relative(p, q, parents)
        stamp = message["header"]["stamp"]
        return {"sec": int(stamp["sec"]), "nanosec": int(stamp["nanosec"])}, names, parents, lengths, p, q, \
            local_p, local_q

    def _hierarchy_of(self, names: list[str], parents: np.ndarray):
        """(walk order, parents, arrow lengths in m) of a bone hierarchy, worked out once (it never changes
        within a run); None for parent indices that are not a forest."""
        key = (tuple(names), parents.tobytes())
        found = self._hierarchy.get(key)
        if found is None:
            try:
                order = topological_order(parents)
            except HierarchyError:
                return None
            if len(self._hierarchy) > 16:  # a hostile stream of ever new hierarchies
                self._hierarchy.clear()
            lengths = [self._lengths.get(name, 0.0) * 1e-3 for name in names]
            found = self._hierarchy[key] = (order, parents.copy(), lengths)
        return found

    def _fresh(self, stream: str, t_ns: int) -> np.ndarray | None:
        item = self._latest.get(stream)
        if item is None or abs(t_ns - item[0]) > self._max_age_ns:
            return None
        return item[1]

    def _mesh_marker(self, header: dict, t_ns: int) -> dict | None:
        mesh, dec = self._mesh, self._decimation
        if mesh is None or abs(t_ns - mesh[0]) > self._max_age_ns:
            return None
        if dec is None or self._topology is None or mesh[1] != self._topology[0] \
                or mesh[2].shape[0] != self._topology[1]:
            self.ignored["mesh"] += 1
            return None
        points = dec.gather(mesh[2])
        if not np.isfinite(points).all():
            self.ignored["mesh"] += 1
            return None
        return self._marker(header, "mesh", 0, "TRIANGLE_LIST", self._mesh_rgba, {"x": 1.0, "y": 1.0, "z": 1.0},
                            _metres(points.astype(np.float64)))

    @staticmethod
    def _marker(header: dict, ns: str, mid: int, kind: str, color: dict, scale: dict, points=None,
                pose: dict | None = None) -> dict:
        m = {"header": header, "ns": ns, "id": mid, "type": _MARKER[kind], "action": _MARKER["ADD"],
             "pose": pose or {"orientation": {"w": 1.0}}, "scale": scale, "color": color}
        if points is not None:
            m["points"] = points
        return m

    def _bone_arrows(self, header, parents, lengths, base_p, base_q) -> list[dict]:
        """One ARROW per bone along its x axis, as long as the profile's bone (unknown bones: to their
        first child)."""
        out, width = [], self.config.bone_width_mm * 1e-3
        color = _rgba(BONE_RGBA)
        positions, orientations = base_p.tolist(), base_q.tolist()
        for i, length_m in enumerate(lengths):
            if length_m <= 0:
                children = np.flatnonzero(parents == i)
                if not children.size:
                    continue
                length_m = float(np.linalg.norm(base_p[children[0]] - base_p[i]))
                if length_m <= 0:
                    continue
            (x, y, z), (qx, qy, qz, qw) = positions[i], orientations[i]
            pose = {"position": {"x": x, "y": y, "z": z}, "orientation": {"x": qx, "y": qy, "z": qz, "w": qw}}
            out.append(self._marker(header, "bones", i, "ARROW", color,
                                    {"x": length_m, "y": width, "z": width}, pose=pose))
        return out

    def _transforms(self, stamp, names, parents, local_p, local_q) -> list[dict]:
        c = self.config
        out = []
        for i, ((x, y, z), (qx, qy, qz, qw)) in enumerate(zip(local_p.tolist(), local_q.tolist())):
            parent = int(parents[i])
            out.append({"header": {"stamp": stamp, "frame_id": c.base_frame if parent < 0 else
                                   c.bone_frame(names[parent])},
                        "child_frame_id": c.bone_frame(names[i]),
                        "transform": {"translation": {"x": x, "y": y, "z": z},
                                      "rotation": {"x": qx, "y": qy, "z": qz, "w": qw}}})
        return out
