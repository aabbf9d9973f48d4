"""A recording into Rerun columns: one Rerun row per recorded message and entity, sent a chunk at a time.

`convert(timeline, rec)` converts a :class:`softtwin.replay.timeline.Timeline` (one or more
files, a split session as one timeline) on the given ``rr.RecordingStream``; where the stream goes (an
.rrd file, a spawned viewer, a served web viewer) is the caller's business. A chunked MCAP (every
recording softtwin writes) goes a batch of messages at a time through `softtwin.view.fileconv`; the
`Converter` here takes one message at a time (live viewing, `softtwin.view.live`, feeds it Zenoh
samples; an unchunked MCAP goes through it too) and defines what both log: the same entities, styles,
timelines and values.

Entity layout (``<r>`` is the robot id; ``reprocessed/<stream>`` streams get a
``reprocessed/`` infix):

- ``/world/<r>/mesh``: Mesh3D, topology (triangles, rest pose) static, translucent; vertex positions
  per frame, at most at the viewer rate and only when some vertex moved visibly (`ConvertConfig`)
- ``/world/<r>/armature/joints`` + ``/bones`` and ``/world/<r>/truth/armature/...``: Points3D + LineStrips3D
- ``/world/<r>/markers`` (predicted, orange) and ``/world/<r>/truth/markers`` (green): Points3D
- ``/world/<r>/spline``: LineStrips3D
- ``/camera/<r>/image``: EncodedImage (the JPEG bytes as recorded); when the camera model is
  known (a virtual-actuator session: the renderer's pinhole + distortion), the predicted and
  true markers and the spline projected over it: ``/camera/<r>/markers``,
  ``/camera/<r>/truth/markers``, ``/camera/<r>/spline`` (Points2D / LineStrips2D, pixels)
- ``/camera/<r>/footage/markers``: Points2D, markers extracted from the frames (pixels)
- ``/world/<r>/footage/markers_mm``: Points3D, the same markers on the bending plane (mm)
- ``/signals/sensors/<r>``: Scalars, one series per sensor channel
- ``/signals/error/<r>/markers``: Scalars, per-marker distance (mm) between prediction and
  truth of the same header stamp, logged when the second of the pair arrives
- ``/signals/diag/<r>/<stage>/step_time_us`` and ``/latency_us``: Scalars (p50, p99)

Timelines: ``message_log_time`` and ``message_publish_time`` (timestamps, the MCAP record's
log and publish times; the names `rerun mcap convert` uses, and ``log_time`` itself is
reserved: the Rerun SDK overwrites it with the wall clock of the logging call) and
``message`` (the index of the message in the recording). Live: log time = receive time,
publish time = the header stamp (acquisition time).
"""

from __future__ import annotations

import time
from collections import Counter, OrderedDict
from dataclasses import dataclass, field
from typing import Callable, Iterable

import numpy as np
import rerun as rr
from tqdm import tqdm

from softtwin.errors import ConfigError
from softtwin.keys import REPROCESSED, parse_data_key
from softtwin.msgs import SchemaRegistry, stamp_to_ns, type_from_encoding
from softtwin.view.columns import (
    BatchConfig,
    ColumnBatcher,
    image_columns,
    mesh_columns,
    points_columns,
    scalars_columns,
    strips_columns,
)
from softtwin.view.fileconv import convert_chunked
from softtwin.view.mcapscan import chunked
from softtwin.view.rate import MeshBudget

PREDICTED_COLOR = (255, 140, 0)
TRUTH_COLOR = (40, 200, 80)
BONE_COLOR = (230, 230, 230)
TRUTH_BONE_COLOR = (40, 200, 80, 160)
SPLINE_COLOR = (80, 160, 255)
FOOTAGE_COLOR = (255, 60, 200)
MESH_COLOR = (200, 170, 150, 110)  # translucent: markers, spline and bones show through the skin
MARKER_RADIUS_MM = 2.2
PAIR_WINDOW = 1000  # unmatched prediction/truth stamps kept for the error series
CURVATURE_OK, CURVATURE_STRAIGHT = 0, 2  # Curvature.msg STATUS_OK, STATUS_STRAIGHT


@dataclass
class ConvertStats:
    messages: int = 0                       # softtwin messages read
    logged: Counter = field(default_factory=Counter)   # entity path -> samples logged (non-static)
    static: Counter = field(default_factory=Counter)   # entity path -> static logs
    skipped: Counter = field(default_factory=Counter)  # reason -> count
    wall_s: float = 0.0
    cpu_s: float = 0.0                      # process CPU time (every thread: Rerun's encoder too)


def softtwin_topics(topics: Iterable[str]) -> list[str]:
    return [t for t in topics if parse_data_key(t) is not None]


def _xyz(flat: np.ndarray, dims: int) -> np.ndarray:
    a = np.asarray(flat, dtype=np.float64)
    dims = int(dims) if dims else 3
    if dims not in (2, 3) or a.size % dims:
        raise ValueError(f"bad point array: {a.size} values, dims {dims}")
    a = a.reshape(-1, dims)
    if dims == 2:
        a = np.column_stack([a, np.zeros(len(a))])
    return a


def _chain_to_base(pos: list, quats: list, parents: list) -> list:
    """Parent-relative bone heads -> base frame, in plain floats: for a handful of bones, numpy's per-call
    overhead on 3- and 4-vectors cost more than the arithmetic."""
    world: list = [None] * len(pos)
    world_q: list = [None] * len(pos)
    for i, p in enumerate(parents):  # parents come before children in the bone table
        if p < 0:
            world[i], world_q[i] = pos[i], quats[i]
            continue
        x, y, z, w = world_q[p]
        vx, vy, vz = pos[i]
        # v + 2 u x (u x v + w v), u = (x, y, z)
        cx, cy, cz = y * vz - z * vy + w * vx, z * vx - x * vz + w * vy, x * vy - y * vx + w * vz
        px, py, pz = world[p]
        world[i] = (px + vx + 2 * (y * cz - z * cy), py + vy + 2 * (z * cx - x * cz), pz + vz + 2 * (x * cy - y * cx))
        bx, by, bz, bw = quats[i]
        world_q[i] = (w * bx + x * bw + y * bz - z * by, w * by - x * bz + y * bw + z * bx,
                      w * bz + x * by - y * bx + z * bw, w * bw - x * bx - y * by - z * bz)
    return world


def bone_positions(msg: dict) -> tuple[np.ndarray, np.ndarray]:
    """World (base-frame) bone heads and parent indices of an ArmaturePose."""
    pos = np.asarray(msg["positions_mm"], dtype=np.float64).reshape(-1, 3)
    parents = np.asarray(msg["parent_indices"], dtype=np.int64)
    if len(parents) != len(pos):
        raise ValueError("parent_indices and positions_mm disagree")
    if not msg.get("relative_to_parent"):
        return pos, parents
    quats = np.asarray(msg["orientations_xyzw"], dtype=np.float64).reshape(-1, 4)
    if len(quats) != len(pos):
        raise ValueError("orientations_xyzw and positions_mm disagree")
    if any(p >= i for i, p in enumerate(parents.tolist())):
        raise ValueError("a bone's parent must come before it")
    world = _chain_to_base(pos.tolist(), quats.tolist(), parents.tolist())
    return np.array(world, dtype=np.float64), parents


@dataclass(frozen=True)
class ConvertConfig:
    """What the view keeps of the heavy streams. Mesh frames are most of a recording's bytes: at most
    `mesh_hz` of them a second (the live viewer's rate; None: every frame), and only those in which some
    vertex moved more than `mesh_tolerance_mm` since the frame last shown (0: every frame)."""

    mesh_hz: float | None = 30.0
    mesh_tolerance_mm: float = 0.5
    batch: BatchConfig = BatchConfig()

    def __post_init__(self) -> None:
        if self.mesh_hz is not None and not self.mesh_hz > 0:
            raise ConfigError(f"the mesh rate must be positive, got {self.mesh_hz}")
        if not self.mesh_tolerance_mm >= 0:
            raise ConfigError(f"the mesh tolerance must be 0 or more, got {self.mesh_tolerance_mm}")


def _build_points3(parts):
    return points_columns(parts, 3)


def _build_points2(parts):
    return points_columns(parts, 2)


def _build_strips3(parts):
    return strips_columns(parts, 3)


def _build_strips2(parts):
    return strips_columns(parts, 2)


def _projected(build, project):
    """Rows of base-frame mm, projected to pixels in one call when the batch goes out."""
    def run(parts):
        flat = project(np.concatenate([p.reshape(-1, 3) for p in parts]))
        out, at = [], 0
        for p in parts:
            n = p.size // 3
            out.append(flat[at:at + n].reshape(p.shape[:-1] + (2,)))
            at += n
        return build(out)
    return run


class Converter:
    """Stateful: pairs predictions with truth, logs static parts once, and batches rows per entity into
    columns (`ColumnBatcher`). Call `flush()` after the last message (and, live, whenever the input is
    idle) so the rows held go out."""

    def __init__(self, rec: rr.RecordingStream, registry: SchemaRegistry | None = None,
                 project: Callable[[np.ndarray], np.ndarray] | None = None,
                 config: ConvertConfig = ConvertConfig()) -> None:
        self.rec = rec
        self.project = project  # base-frame mm (N, 3) -> camera pixels (N, 2), or None: no overlay
        self.config = config
        self.reg = registry or SchemaRegistry.default()
        self.stats = ConvertStats()
        self.batcher = ColumnBatcher(rec, config.batch)
        self._names_logged: set[str] = set()
        self._pending: dict[tuple[str, str], OrderedDict] = {}
        self._handlers: dict[str, Callable] = {
            "sensors/raw": self._sensors, "markers": self._markers, "truth/markers": self._markers,
            "spline": self._spline, "armature": self._armature, "truth/armature": self._armature,
            "mesh": self._mesh, "mesh/topology": self._topology, "camera/image": self._camera,
            "footage/markers": self._footage, "footage/markers_mm": self._footage_mm,
            "camera/radius": self._curvature, "truth/radius": self._curvature, "radius": self._curvature,
        }
        self._coords_logged = False
        self._labels_logged: dict[str, tuple] = {}
        self._mesh_budget: dict[str, MeshBudget] = {}
        self._mesh_last: dict[str, np.ndarray] = {}
        self._bone_pairs: dict[bytes, np.ndarray] = {}
        self._proj_build = {}
        if project is not None:
            self._proj_build = {"points": _projected(_build_points2, project),
                                "strips": _projected(_build_strips2, project)}
        self._t = (0, 0, 0)  # the current message: (index, log time, publish time)

    # -- logging helpers -------------------------------------------------------------------
    def _log(self, path: str, *archetypes, static: bool = False) -> None:
        self.rec.log(path, *archetypes, static=static)
        (self.stats.static if static else self.stats.logged)[path] += 1

    def _row(self, path: str, build, part, nbytes: int = 0) -> None:
        i, log_ns, pub_ns = self._t
        self.batcher.append(path, build, i, log_ns, pub_ns, part, nbytes)
        self.stats.logged[path] += 1

    def _style(self, path: str, make: Callable[[], object]) -> None:
        """Colours, radii, label visibility: logged once per entity as static (`make` is called only
        then: building an archetype costs more than the row itself), positions per message."""
        if path not in self._names_logged:
            self._names_logged.add(path)
            self._log(path, make(), static=True)

    def _labels(self, path: str, labels, kind=rr.Points3D) -> None:
        """Labels as static, logged again only when they change (ids and bone names do not, in a session):
        strings per row were the largest single cost of a conversion."""
        key = tuple(labels)
        if self._labels_logged.get(path) != key:
            self._labels_logged[path] = key
            self._log(path, kind.from_fields(labels=list(key)), static=True)

    def _series_names(self, path: str, names: list[str], colors=None) -> None:
        if path not in self._names_logged:
            self._names_logged.add(path)
            self._log(path, rr.SeriesLines(names=names, colors=colors), static=True)

    def flush(self) -> None:
        """Send every row held."""
        self.batcher.flush()

    # -- per message -----------------------------------------------------------------------
    def add(self, index: int, sample) -> None:
        """One recorded sample (a `Timeline` sample): its MCAP log and publish times."""
        self.add_message(sample.key, sample.encoding, sample.payload, sample.log_time_ns, sample.publish_time_ns,
                         index=index)

    def add_message(self, key: str, encoding: str, payload: bytes, log_time_ns: int,
                    publish_time_ns: int | None = None, index: int | None = None) -> str | None:
        """One softtwin message, recorded or live. `publish_time_ns` None: the header stamp (live, where
        the source's acquisition time is what a person scrubs by); `index` None: a running count.

        Returns the stream logged, or None when the message was skipped (counted in `stats.skipped`)."""
        parsed = parse_data_key(key)
        if parsed is None:
            self.stats.skipped["not a softtwin key"] += 1
            return None
        robot, stream = parsed
        infix = ""
        if stream.startswith(REPROCESSED + "/"):
            stream, infix = stream[len(REPROCESSED) + 1:], REPROCESSED + "/"
        handler = self._handlers.get(stream)
        if handler is None and stream.startswith("diag/"):
            handler = self._diag
        if handler is None:
            self.stats.skipped[f"no view for stream {stream}"] += 1
            return None
        type_name = type_from_encoding(encoding)
        if type_name is None:
            self.stats.skipped[f"not CDR ({encoding})"] += 1
            return None
        try:
            msg = self.reg.decode(type_name, payload)
        except Exception:
            self.stats.skipped[f"undecodable {stream}"] += 1
            return None
        if publish_time_ns is None:
            try:
                publish_time_ns = stamp_to_ns(msg["header"]["stamp"])
            except (KeyError, TypeError, ValueError):
                publish_time_ns = log_time_ns
        if index is None:
            index = self.stats.messages
        self.stats.messages += 1
        if not self._coords_logged:
            self._coords_logged = True
            self._log("/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self._t = (int(index), int(log_time_ns), int(publish_time_ns))
        try:
            logged = handler(robot, infix, stream, msg)
        except (ValueError, KeyError, IndexError):
            self.stats.skipped[f"malformed {stream}"] += 1
            return None
        return None if logged is False else stream

    def _sensors(self, robot, infix, stream, msg) -> None:
        path = f"/signals/sensors/{robot}" + (f"/{infix[:-1]}" if infix else "")
        values = np.asarray(msg["values"], dtype=np.float64)
        self._series_names(path, list(msg["channel_names"]))
        self._row(path, scalars_columns, values)

    def _markers(self, robot, infix, stream, msg) -> None:
        truth = stream.startswith("truth/")
        pts = _xyz(msg["positions"], msg["dims"])
        ids = np.asarray(msg["ids"], dtype=np.int64)
        if len(ids) != len(pts):
            ids = np.arange(len(pts))
        color = TRUTH_COLOR if truth else PREDICTED_COLOR
        path = f"/world/{robot}/{infix}{stream}"
        # predictions drawn larger than the truth they sit on: an orange ring round each green marker
        radius = MARKER_RADIUS_MM * (0.65 if truth else 1.0)
        self._style(path, lambda: rr.Points3D.from_fields(colors=color, radii=radius, show_labels=truth))
        if truth:
            self._labels(path, map(str, ids))
        self._row(path, _build_points3, pts)
        if self.project is not None and msg.get("units", "mm") == "mm":
            path = f"/camera/{robot}/{infix}{stream}"
            self._style(path, lambda: rr.Points2D.from_fields(colors=color, radii=4.0 if truth else 2.5))
            self._row(path, self._proj_build["points"], pts)
        self._pair(robot, infix, "truth" if truth else "pred", stamp_to_ns(msg["header"]["stamp"]), ids, pts)

    def _footage(self, robot, infix, stream, msg) -> None:
        """Markers extracted from the frames, already in pixels: drawn over the camera image."""
        if msg.get("units") != "px" or int(msg["dims"]) != 2:
            raise ValueError("footage markers must be 2D pixels")
        pts = np.asarray(msg["positions"], dtype=np.float64).reshape(-1, 2)
        path = f"/camera/{robot}/{infix}footage/markers"
        self._style(path, lambda: rr.Points2D.from_fields(colors=FOOTAGE_COLOR, radii=3.0, show_labels=False))
        self._row(path, _build_points2, pts)

    def _footage_mm(self, robot, infix, stream, msg) -> None:
        """Markers from the frames on the bending plane (base frame, mm): beside the others in 3D."""
        pts = _xyz(msg["positions"], msg["dims"])
        path = f"/world/{robot}/{infix}footage/markers_mm"
        self._style(path, lambda: rr.Points3D.from_fields(colors=FOOTAGE_COLOR, radii=0.8 * MARKER_RADIUS_MM,
                                                  show_labels=False))
        self._row(path, _build_points3, pts)

    def _pair(self, robot, infix, side, stamp, ids, pts) -> None:
        pend = self._pending.setdefault((robot, infix), OrderedDict())
        other = "pred" if side == "truth" else "truth"
        entry = pend.get(stamp)
        if entry is not None and other in entry:
            o_ids, o_pts = entry.pop(other)
            del pend[stamp]
            if len(ids) == len(o_ids) and np.array_equal(ids, o_ids):  # the usual case: same markers, same order
                common, d = ids, pts - o_pts
            else:
                common, ia, ib = np.intersect1d(ids, o_ids, return_indices=True)
                if len(common) == 0:
                    return
                d = pts[ia] - o_pts[ib]
            err = np.sqrt(np.einsum("ij,ij->i", d, d))
            path = f"/signals/error/{robot}/{infix}markers"
            self._series_names(path, [f"marker {i}" for i in common])
            self._row(path, scalars_columns, err)
            return
        pend.setdefault(stamp, {})[side] = (ids, pts)
        while len(pend) > PAIR_WINDOW:
            pend.popitem(last=False)

    def _spline(self, robot, infix, stream, msg) -> None:
        pts = _xyz(msg["points_mm"], msg["dims"])
        path = f"/world/{robot}/{infix}spline"
        self._style(path, lambda: rr.LineStrips3D.from_fields(colors=SPLINE_COLOR, radii=0.5))
        self._row(path, _build_strips3, pts[None])
        if self.project is not None:
            path = f"/camera/{robot}/{infix}spline"
            self._style(path, lambda: rr.LineStrips2D.from_fields(colors=SPLINE_COLOR, radii=1.0))
            self._row(path, self._proj_build["strips"], pts[None])

    def _armature(self, robot, infix, stream, msg) -> None:
        pos, parents = bone_positions(msg)
        truth = stream.startswith("truth/")
        base = f"/world/{robot}/{infix}{stream}"
        color = TRUTH_BONE_COLOR if truth else BONE_COLOR
        key = parents.tobytes()
        pairs = self._bone_pairs.get(key)
        if pairs is None:  # (bones, 2) parent/child rows, the same every message of a robot
            child = np.flatnonzero((parents >= 0) & (parents < len(pos)))
            pairs = self._bone_pairs[key] = np.column_stack([parents[child], child])
        segs = pos[pairs]  # (bones, 2, 3): one array, not a list
        # bone names are there for hovering; drawn, they sit on the marker ids (the same places along the layer)
        self._style(f"{base}/joints", lambda: rr.Points3D.from_fields(colors=color, radii=1.0, show_labels=False))
        if not truth:
            self._labels(f"{base}/joints", msg["bone_names"])
        self._row(f"{base}/joints", _build_points3, pos)
        self._style(f"{base}/bones", lambda: rr.LineStrips3D.from_fields(colors=color, radii=0.6))
        self._row(f"{base}/bones", _build_strips3, segs)

    def _topology(self, robot, infix, stream, msg) -> None:
        tri = np.asarray(msg["triangle_indices"], dtype=np.uint32).reshape(-1, 3)
        rest = np.asarray(msg["rest_positions_mm"], dtype=np.float32).reshape(-1, 3)
        path = f"/world/{robot}/{infix}mesh"
        self._mesh_last.pop(path, None)
        self._log(path, rr.Mesh3D(vertex_positions=rest, triangle_indices=tri, albedo_factor=MESH_COLOR),
                  static=True)

    def _mesh(self, robot, infix, stream, msg) -> bool:
        """A frame only when the budget allows and it shows a visible change (see `ConvertConfig`)."""
        v = np.asarray(msg["positions_mm"], dtype=np.float32).reshape(-1, 3)
        path = f"/world/{robot}/{infix}mesh"
        cfg = self.config
        if cfg.mesh_hz is not None:
            budget = self._mesh_budget.get(path)
            if budget is None:
                budget = self._mesh_budget[path] = MeshBudget(cfg.mesh_hz)
            if not budget.take(self._t[1]):
                self.stats.skipped["mesh frames above the viewer rate"] += 1
                return False
        last = self._mesh_last.get(path)
        if (cfg.mesh_tolerance_mm > 0 and last is not None and last.shape == v.shape
                and float(np.abs(v - last).max()) <= cfg.mesh_tolerance_mm):
            self.stats.skipped["mesh frames without a visible change"] += 1
            return False
        self._mesh_last[path] = v
        self._row(path, mesh_columns, v, v.nbytes)
        return True

    def _camera(self, robot, infix, stream, msg) -> None:
        fmt = str(msg.get("format", "")).lower()
        media = "image/png" if "png" in fmt else "image/jpeg"
        data = msg["data"]
        blob = data.tobytes() if hasattr(data, "tobytes") else bytes(data)
        self._row(f"/camera/{robot}/{infix}image", image_columns, (blob, media), len(blob))

    def _curvature(self, robot, infix, stream, msg) -> None:
        """Curvature in 1/m (finite for a straight actuator, where the radius is infinite); a frame
        without a fit logs nothing, so the series shows a gap rather than a made-up number."""
        status = int(msg["status"])
        if status not in (CURVATURE_OK, CURVATURE_STRAIGHT):
            self.stats.skipped[f"{stream}: no fit (status {status})"] += 1
            return False
        source = {"camera/radius": "camera", "truth/radius": "truth", "radius": "model"}[stream]
        path = f"/signals/curvature/{robot}/{infix}{source}"
        self._series_names(path, [f"{infix}{source} curvature (1/m)"])
        self._row(path, scalars_columns, np.array([1000.0 * float(msg["curvature_per_mm"])]))

    def _diag(self, robot, infix, stream, msg) -> None:
        stage = stream[len("diag/"):]
        base = f"/signals/diag/{robot}/{stage}"
        rows = []
        for name, keys in (("step_time_us", ("step_time_p50_us", "step_time_p99_us")),
                           ("latency_us", ("latency_p50_us", "latency_p99_us"))):
            rows.append((f"{base}/{name}", name, np.array([float(msg[k]) for k in keys])))
        for path, name, values in rows:
            self._series_names(path, [f"{stage} {name[:-3]} p50", f"{stage} {name[:-3]} p99"])
            self._row(path, scalars_columns, values)


def camera_projector(timeline) -> Callable[[np.ndarray], np.ndarray] | None:
    """Base-frame mm -> camera pixels with the session's camera model (recorded as an attachment or
    metadata, or the virtual camera's for a `sim` session); None when the recording has none."""
    # lazy: pulls in cv2
    from softtwin.camera.model import CameraModelError, model_from_session

    try:
        model = model_from_session(timeline.attachments(), timeline.session_metadata())
    except (CameraModelError, ValueError):
        return None
    if model is None:
        return None
    fast = _numpy_projector(model)
    if fast is not None:
        return fast

    def project(points_mm: np.ndarray) -> np.ndarray:
        return model.base_mm_to_pixels(np.asarray(points_mm, dtype=np.float64))

    return project


def _numpy_projector(model) -> Callable[[np.ndarray], np.ndarray] | None:
    """`model.base_mm_to_pixels` (OpenCV's pinhole with radial and tangential distortion, up to 8 coefficients)
    in numpy: `cv2.projectPoints` computes its Jacobian on every call, which cost more than the conversion of
    the points themselves. None for a distortion model it does not cover (thin prism, tilted sensor)."""
    # lazy: pulls in cv2
    import cv2

    dist = np.asarray(model.calibration.dist_coeffs, dtype=np.float64).ravel()
    if len(dist) not in (0, 4, 5, 8):
        return None
    k = np.zeros(8)
    k[:len(dist)] = dist
    k1, k2, p1, p2, k3, k4, k5, k6 = k.tolist()
    cam = np.asarray(model.calibration.camera_matrix, dtype=np.float64)
    fx, cx, fy, cy = cam[0, 0], cam[0, 2], cam[1, 1], cam[1, 2]  # OpenCV ignores a skew term
    rot, _ = cv2.Rodrigues(np.asarray(model.rvec, dtype=np.float64).reshape(3, 1))
    rt = np.ascontiguousarray(rot.T)
    t = np.asarray(model.tvec_mm, dtype=np.float64).ravel()

    def project(points_mm: np.ndarray) -> np.ndarray:
        q = np.asarray(points_mm, dtype=np.float64)
        if len(q) == 0:
            return np.zeros((0, 2))
        c = q @ rt + t
        z = c[:, 2]
        z = np.where(z != 0, 1.0 / np.where(z != 0, z, 1.0), 1.0)  # as OpenCV: z = 0 maps to the image centre
        x, y = c[:, 0] * z, c[:, 1] * z
        r2 = x * x + y * y
        radial = (1 + ((k3 * r2 + k2) * r2 + k1) * r2) / (1 + ((k6 * r2 + k5) * r2 + k4) * r2)
        a1, a2, a3 = 2 * x * y, r2 + 2 * x * x, r2 + 2 * y * y
        xd = x * radial + p1 * a1 + p2 * a2
        yd = y * radial + p1 * a3 + p2 * a1
        return np.column_stack([fx * xd + cx, fy * yd + cy])

    return project


def convert(timeline, rec: rr.RecordingStream, *, progress: bool | None = None,
            project: Callable[[np.ndarray], np.ndarray] | None = None,
            config: ConvertConfig = ConvertConfig()) -> ConvertStats:
    """Log every softtwin message of `timeline` on `rec` in columns; returns what was logged.

    The timeline is read as a stream (one MCAP chunk at a time) and each entity's rows go out once
    a batch is full, so memory stays bounded by the batch sizes whatever the recording's length.
    `project` maps base-frame mm to camera pixels for the 2D overlay (see `camera_projector`)."""
    conv = Converter(rec, project=project, config=config)
    t0, c0 = time.perf_counter(), time.process_time()
    bar = tqdm(total=timeline.message_count, unit="msg", desc="view", disable=(progress is False) or None,
               leave=False, mininterval=0.5)
    try:
        if chunked(timeline):
            convert_chunked(timeline, conv, on_chunk=bar.update)
        else:  # an unchunked MCAP: message by message
            add = conv.add
            i = -1
            for i, sample in enumerate(timeline.samples(file_order=True)):
                add(i, sample)
                if not i & 1023:
                    bar.update(i + 1 - bar.n)
            conv.flush()
            bar.update(i + 1 - bar.n)
    finally:
        bar.close()
    conv.stats.wall_s = time.perf_counter() - t0
    conv.stats.cpu_s = time.process_time() - c0
    return conv.stats
