"""The two reconstruction variants scored side by side on one recording (pure functions).

The paper compares the marker variant (network -> markers -> spline -> bones) with the holistic one
(network -> free pose parameters -> bones). Each leaves an armature: the live `armature` and, after
`softtwin reprocess --model OTHER.onnx`, `reprocessed/armature`. Both are scored the same way:

- markers: recovered from the armature by forward kinematics (`softtwin.shape.forward`) and paired
  with the truth markers (virtual truth or footage) exactly as the marker stream is;
- bones, against `truth/armature` (the virtual actuator's bone poses), over the bones that move
  (the rigid base never does): position error in mm and orientation error, the angle of the
  rotation between the two orientations, in degrees.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from softtwin.compare.metrics import Comparison, error_stats
from softtwin.compare.tracks import ArmatureTrack, MarkerTrack, RecordingTracks
from softtwin.shape import ArmatureSolver
from softtwin.shape.forward import ArmatureMarkers

VARIANT_STREAMS = ("armature", "reprocessed/armature")
MARKERS_VARIANT = "markers + spline (ffnn, shape)"
HOLISTIC_VARIANT = "holistic (pose)"


@dataclass
class VariantScore:
    label: str
    stream: str
    markers: Comparison | None
    bone_names: list[str]
    bone_position_mm: np.ndarray | None
    """(N, F) distances to the truth bones, F the moving bones."""
    bone_orientation_deg: np.ndarray | None

    def summary(self) -> dict:
        out = {"label": self.label, "stream": self.stream, "bones": list(self.bone_names)}
        if self.markers is not None:
            m = self.markers.summary()
            out.update(marker_pairs=m["pairs"], markers=m["markers"], tip=m["tip"])
        if self.bone_position_mm is not None:
            out["bone_pairs"] = int(self.bone_position_mm.shape[0])
            out["bone_position_mm"] = error_stats(self.bone_position_mm).as_dict()
            out["bone_orientation_deg"] = error_stats(self.bone_orientation_deg).as_dict()
            out["per_bone_position_rmse_mm"] = {n: error_stats(self.bone_position_mm[:, k]).rmse
                                                for k, n in enumerate(self.bone_names)}
        return out


def variant_label(tracks: RecordingTracks, stream: str) -> str:
    """Which variant made an armature stream: the reprocessing stages say it for `reprocessed/armature`,
    the presence of the markers it was fitted to for the live one."""
    if stream.startswith("reprocessed/"):
        stages = tracks.session.get("reprocess.stages", "")
        if not stages:
            try:
                stages = ",".join(json.loads(tracks.session.get("pipeline", "{}")).get("stages", []))
            except (ValueError, AttributeError):
                stages = ""
        return HOLISTIC_VARIANT if "pose" in stages.split(",") else MARKERS_VARIANT
    return MARKERS_VARIANT if "markers" in tracks.markers else HOLISTIC_VARIANT


def armature_marker_track(track: ArmatureTrack, profile) -> MarkerTrack:
    """The markers of every armature in the track, by forward kinematics, with the profile's ids."""
    if list(track.bone_names) != list(profile.bone_names):
        raise ValueError(f"{track.stream} has bones {track.bone_names}, the profile {profile.bone_names}")
    fk = ArmatureMarkers(profile)
    pts = np.stack([fk(p, q) for p, q in zip(track.positions_mm, track.quaternions_xyzw)]) if len(track) else \
        np.zeros((0, profile.markers.count, 3))
    return MarkerTrack(f"{track.stream} -> markers", track.t_ns, np.arange(profile.markers.count), pts)


def nearest_pairs(t_pred: np.ndarray, t_truth: np.ndarray, max_gap_ns: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices (pred, truth) pairing each truth instant with the nearest prediction within `max_gap_ns`."""
    if len(t_pred) == 0 or len(t_truth) == 0:
        return np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp)
    idx = np.clip(np.searchsorted(t_pred, t_truth), 0, len(t_pred) - 1)
    prev = np.clip(idx - 1, 0, len(t_pred) - 1)
    idx = np.where(np.abs(t_pred[prev] - t_truth) < np.abs(t_pred[idx] - t_truth), prev, idx)
    ok = np.abs(t_pred[idx] - t_truth) <= max_gap_ns
    return idx[ok], np.flatnonzero(ok)


def rotation_angle_deg(q_a: np.ndarray, q_b: np.ndarray) -> np.ndarray:
    """The angle of the rotation between unit quaternions (..., 4) and (..., 4), degrees in [0, 180]."""
    a = q_a / np.linalg.norm(q_a, axis=-1, keepdims=True)
    b = q_b / np.linalg.norm(q_b, axis=-1, keepdims=True)
    dot = np.clip(np.abs((a * b).sum(axis=-1)), 0.0, 1.0)
    return np.degrees(2.0 * np.arccos(dot))


def bone_errors(pred: ArmatureTrack, truth: ArmatureTrack, bones: list[str],
                max_gap_ns: int) -> tuple[np.ndarray, np.ndarray]:
    """(N, F) position errors (mm) and orientation errors (deg) of the named bones, paired by stamp."""
    ip, it = nearest_pairs(pred.t_ns, truth.t_ns, max_gap_ns)
    cp = [list(pred.bone_names).index(b) for b in bones]
    ct = [list(truth.bone_names).index(b) for b in bones]
    pos = np.linalg.norm(pred.positions_mm[ip][:, cp] - truth.positions_mm[it][:, ct], axis=-1)
    ang = rotation_angle_deg(pred.quaternions_xyzw[ip][:, cp], truth.quaternions_xyzw[it][:, ct])
    return pos, ang


def moving_bones(profile) -> list[str]:
    """The bones the shape stage does not hold fixed (the rigid base never moves, so it scores nothing)."""
    layout = ArmatureSolver(profile).layout
    return [layout.bone_names[b] for b in layout.free_bones]
