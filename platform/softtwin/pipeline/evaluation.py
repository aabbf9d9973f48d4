"""Live evaluation against the virtual ground truth: latency, marker and bone errors.

Subscribes to a robot's keys in the same process, pairs each prediction with
the truth of the same sensor sample (same header stamp) and keeps the errors.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict

import numpy as np

from softtwin import keys
from softtwin.msgs import stamp_to_ns

_MAX_PENDING = 4096


class TruthComparison:
    def __init__(self, session, robot: str, registry, clock_ns=time.time_ns) -> None:
        self._registry = registry
        self._clock_ns = clock_ns
        self._lock = threading.Lock()
        self._truth: dict[str, OrderedDict[int, np.ndarray]] = {"markers": OrderedDict(), "armature": OrderedDict()}
        self._pred: dict[str, OrderedDict[int, np.ndarray]] = {"markers": OrderedDict(), "armature": OrderedDict()}
        self.marker_errors_mm: list[np.ndarray] = []
        self.bone_errors_mm: list[np.ndarray] = []
        self.latency_us: list[float] = []
        self.decode_errors = 0
        subs = {
            "markers": ("markers", "softtwin_msgs/msg/MarkerSet", "positions", False),
            "truth/markers": ("markers", "softtwin_msgs/msg/MarkerSet", "positions", True),
            "armature": ("armature", "softtwin_msgs/msg/ArmaturePose", "positions_mm", False),
            "truth/armature": ("armature", "softtwin_msgs/msg/ArmaturePose", "positions_mm", True),
        }
        self._subs = [session.declare_subscriber(keys.data_key(robot, stream), self._handler(*spec))
                      for stream, spec in subs.items()]

    def _handler(self, kind: str, type_name: str, field: str, truth: bool):
        def on_sample(sample) -> None:
            received_ns = self._clock_ns()
            try:
                msg = self._registry.decode(type_name, sample.payload.to_bytes())
            except ValueError:
                with self._lock:
                    self.decode_errors += 1
                return
            stamp = stamp_to_ns(msg["header"]["stamp"])
            width = 2 if kind == "markers" and int(msg["dims"]) == 2 else 3
            pos = np.asarray(msg[field], dtype=np.float64).reshape(-1, width)
            with self._lock:
                if kind == "armature" and not truth:
                    self.latency_us.append((received_ns - stamp) / 1e3)
                mine, other = (self._truth, self._pred) if truth else (self._pred, self._truth)
                match = other[kind].pop(stamp, None)
                if match is None:
                    mine[kind][stamp] = pos
                    if len(mine[kind]) > _MAX_PENDING:
                        mine[kind].popitem(last=False)
                    return
                pred, ref = (match, pos) if truth else (pos, match)
                if pred.shape != ref.shape:
                    return
                err = np.linalg.norm(pred - ref, axis=1)
                (self.marker_errors_mm if kind == "markers" else self.bone_errors_mm).append(err)
        return on_sample

    def summary(self) -> dict:
        with self._lock:
            markers = np.array(self.marker_errors_mm) if self.marker_errors_mm else np.zeros((0, 0))
            bones = np.array(self.bone_errors_mm) if self.bone_errors_mm else np.zeros((0, 0))
            latency = np.asarray(self.latency_us)
        out: dict = {"pairs_markers": int(markers.shape[0]), "pairs_bones": int(bones.shape[0])}
        if markers.size:
            moving = markers[:, 1:]
            out.update(marker_rmse_mm=float(np.sqrt(np.mean(moving ** 2))),
                       marker_p95_mm=float(np.percentile(moving, 95)),
                       tip_rmse_mm=float(np.sqrt(np.mean(markers[:, -1] ** 2))))
        if bones.size:
            moving = bones[:, 1:]
            out.update(bone_rmse_mm=float(np.sqrt(np.mean(moving ** 2))), bone_p95_mm=float(np.percentile(moving, 95)))
        if latency.size:
            out.update(latency_p50_us=float(np.percentile(latency, 50)),
                       latency_p99_us=float(np.percentile(latency, 99)))
        return out

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
