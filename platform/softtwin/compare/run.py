"""One comparison run: choose the streams, align them, compute the errors, keep the notes.

What is compared with what:
- the reconstruction: `markers` (live) or `reprocessed/markers` (a new model run offline),
  with the spline the shape stage recorded for the same stamps;
- the truth: `truth/markers` (the virtual actuator's exact markers), `footage/markers_mm`
  (markers extracted from the camera frames, on the board plane), or a video file given on
  the command line, aligned by an offset given or estimated from the motion;
- optionally a control: the same model fed shuffled inputs.
Nothing missing is fatal: each gap becomes a note in the report and the rest is still done.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from softtwin.compare.align import OffsetEstimate, interpolate_at
from softtwin.compare.bins import bin_scores, calibrated_unit, difficulty_masks
from softtwin.compare.control import recording_profile, shuffled_control
from softtwin.compare.metrics import Comparison, compare_markers
from softtwin.compare.tracks import (
    PREDICTION_STREAMS,
    TRUTH_STREAMS,
    CompareError,
    MarkerTrack,
    RecordingTracks,
    SplineTrack,
    load_tracks,
)
from softtwin.compare.variants import (
    VARIANT_STREAMS,
    VariantScore,
    armature_marker_track,
    bone_errors,
    moving_bones,
    variant_label,
)
from softtwin.compare.video import video_truth
from softtwin.errors import ConfigError
from softtwin.ids import validate_robot_id

TRUTH_CHOICES = ("auto", "sim", "footage", "video")
_TRUTH_STREAM = {"sim": "truth/markers", "footage": "footage/markers_mm"}


@dataclass(frozen=True)
class CompareOptions:
    robot: str | None = None
    prediction: str = "auto"
    truth: str = "auto"
    video: Path | None = None
    video_offset_s: float | None = None
    auto_offset: bool = False
    max_offset_s: float = 30.0
    camera_model: Path | None = None
    control: bool = False
    control_seed: int = 0
    model: Path | None = None
    profile: str | None = None
    max_gap_ms: float = 20.0

    def __post_init__(self) -> None:
        if self.robot is not None:
            validate_robot_id(self.robot)
        if self.prediction not in ("auto",) + PREDICTION_STREAMS:
            raise ConfigError(f"--prediction must be one of auto, {', '.join(PREDICTION_STREAMS)}")
        if self.truth not in TRUTH_CHOICES:
            raise ConfigError(f"--truth must be one of {', '.join(TRUTH_CHOICES)}")
        if self.video is None and (self.video_offset_s is not None or self.auto_offset):
            raise ConfigError("--video-offset and --auto-offset need --video")
        if self.video is not None and self.video_offset_s is not None and self.auto_offset:
            raise ConfigError("give either --video-offset or --auto-offset, not both")
        if self.truth == "video" and self.video is None:
            raise ConfigError("--truth video needs --video")
        if not self.max_gap_ms > 0 or not self.max_offset_s > 0:
            raise ConfigError("--max-gap-ms and --max-offset must be positive")
        if self.video_offset_s is not None and not np.isfinite(self.video_offset_s):
            raise ConfigError("--video-offset must be a finite number of seconds")


@dataclass
class CompareResult:
    robot: str
    prediction: str
    truth: str
    comparisons: list[Comparison] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    offset: OffsetEstimate | None = None
    video_offset_s: float | None = None
    tracks: RecordingTracks | None = None
    control_permutation: list[int] | None = None
    video_frames: dict = field(default_factory=dict)
    variants: list = field(default_factory=list)
    """`VariantScore`s of the armature streams (markers + spline vs holistic), side by side."""
    bins: dict = field(default_factory=dict)
    """The main comparison's marker errors by difficulty (`softtwin.compare.bins`), when the recording has
    the virtual actuator's `truth/state`."""

    @property
    def main(self) -> Comparison | None:
        return self.comparisons[0] if self.comparisons else None


def pick_prediction(tracks: RecordingTracks, choice: str) -> MarkerTrack:
    if choice != "auto":
        if choice not in tracks.markers:
            raise CompareError(f"no {choice} stream for robot {tracks.robot} in this recording")
        return tracks.markers[choice]
    for name in ("reprocessed/markers", "markers"):
        if name in tracks.markers and len(tracks.markers[name]):
            return tracks.markers[name]
    raise CompareError(f"no reconstruction (markers) for robot {tracks.robot} in this recording: nothing to compare")


def spline_for(tracks: RecordingTracks, prediction: str) -> SplineTrack | None:
    name = "reprocessed/spline" if prediction.startswith("reprocessed/") else "spline"
    return tracks.splines.get(name)


def pair(label: str, pred: MarkerTrack, truth: MarkerTrack, splines: SplineTrack | None,
         max_gap_ns: int) -> Comparison:
    """Errors of `pred` at each truth instant (interpolated between its neighbours)."""
    common = np.intersect1d(pred.ids, truth.ids)
    if len(common) == 0:
        raise CompareError(f"{pred.stream} and {truth.stream} have no marker id in common "
                           f"({list(pred.ids)} vs {list(truth.ids)})")
    pc = np.searchsorted(pred.ids, common)
    tc = np.searchsorted(truth.ids, common)
    at = interpolate_at(pred.t_ns, pred.points_mm[:, pc], truth.t_ns, max_gap_ns)
    ok = np.isfinite(at).any(axis=(1, 2))
    t_ns = truth.t_ns[ok]
    curves = None
    if splines is not None and len(splines):
        idx = np.clip(np.searchsorted(splines.t_ns, t_ns), 0, len(splines) - 1)
        prev = np.clip(idx - 1, 0, len(splines) - 1)
        use_prev = np.abs(splines.t_ns[prev] - t_ns) < np.abs(splines.t_ns[idx] - t_ns)
        idx = np.where(use_prev, prev, idx)
        close = np.abs(splines.t_ns[idx] - t_ns) <= max_gap_ns
        curves = [splines.points_mm[i] if c else None for i, c in zip(idx, close)]
    return compare_markers(label, t_ns, common, at[ok], truth.points_mm[ok][:, tc], curves)


def pick_truth(tracks: RecordingTracks, choice: str, notes: list[str]) -> MarkerTrack | None:
    if choice in _TRUTH_STREAM:
        stream = _TRUTH_STREAM[choice]
        track = tracks.markers.get(stream)
        if track is None or not len(track):
            notes.append(f"no {stream} stream in the recording (--truth {choice})")
            return None
        return track
    for stream in TRUTH_STREAMS:
        track = tracks.markers.get(stream)
        if track is not None and len(track):
            return track
    if tracks.footage_px_frames:
        notes.append(f"{tracks.footage_px_frames} footage marker sets are in pixels only (no camera model when "
                     "recorded): give --video with --camera-model, or record with a camera model")
    notes.append("no truth stream (truth/markers or footage/markers_mm) in the recording: no errors to report")
    return None


def run_compare(sources: list[Path], options: CompareOptions, progress: bool = False,
                say=lambda _m: None) -> CompareResult:
    tracks = load_tracks(sources, options.robot, keep_sensors=options.control, progress=progress)
    try:
        pred = pick_prediction(tracks, options.prediction)
    except CompareError:
        pred = armature_prediction(tracks, options)
        if pred is None:
            raise
    splines = spline_for(tracks, pred.stream)
    result = CompareResult(robot=tracks.robot, prediction=pred.stream, truth="", tracks=tracks)
    for reason, n in sorted(tracks.skipped.items()):
        result.notes.append(f"skipped {n} messages: {reason}")
    if splines is None:
        result.notes.append("no spline recorded: the curve distance uses the spline through the predicted markers")
    max_gap_ns = int(options.max_gap_ms * 1e6)
    truth: MarkerTrack | None = None
    if options.video is not None:
        truth = video_truth(options, tracks, pred, result, say=say)
    else:
        truth = pick_truth(tracks, options.truth, result.notes)
    if truth is None:
        result.variants = score_variants(tracks, options, None, max_gap_ns, result.notes)
        return result
    result.truth = truth.stream
    say(f"compare: {pred.stream} ({len(pred)}) against {truth.stream} ({len(truth)})")
    main = pair(pred.stream, pred, truth, splines, max_gap_ns)
    if len(main.t_ns) == 0:
        result.notes.append(f"no {truth.stream} sample lies within {options.max_gap_ms:g} ms of a reconstruction: "
                            "check the offset or the robot")
    result.comparisons.append(main)
    if tracks.state is not None and len(main.t_ns):
        result.bins = bin_scores(main.marker_error_mm, difficulty_masks(tracks.state, main.t_ns, max_gap_ns,
                                                                        calibrated_unit(tracks.attachments)))
    if options.control:
        try:
            profile = recording_profile(tracks, options.profile)
            camera = None
            if options.camera_model is not None:
                # lazy: pulls in cv2
                from softtwin.camera.model import CameraModel, CameraModelError
                try:
                    camera = CameraModel.load(options.camera_model)
                except CameraModelError as exc:
                    raise CompareError(str(exc)) from None
            control = shuffled_control(tracks, profile, options.model, options.control_seed, camera)
        except CompareError as exc:
            result.notes.append(f"no shuffled control: {exc}")
        else:
            result.comparisons.append(pair("control: shuffled inputs", control.markers, truth, control.splines,
                                           max_gap_ns))
            result.control_permutation = [int(i) for i in control.permutation]
    result.variants = score_variants(tracks, options, truth, max_gap_ns, result.notes)
    return result


def armature_prediction(tracks: RecordingTracks, options: CompareOptions) -> MarkerTrack | None:
    """A recording of the holistic variant has no markers: its armature's markers (forward kinematics) are the
    reconstruction then; None when there is no armature either, or another stream was asked for."""
    if options.prediction != "auto":
        return None
    for stream in VARIANT_STREAMS:
        track = tracks.armatures.get(stream)
        if track is not None and len(track):
            try:
                return armature_marker_track(track, recording_profile(tracks, options.profile))
            except (CompareError, ValueError):
                return None
    return None


def score_variants(tracks: RecordingTracks, options: CompareOptions, truth: MarkerTrack | None, max_gap_ns: int,
                   notes: list[str]) -> list:
    """Every armature stream scored the same way: markers by forward kinematics against `truth`, bones
    against truth/armature (see `softtwin.compare.variants`)."""
    streams = [s for s in VARIANT_STREAMS if s in tracks.armatures and len(tracks.armatures[s])]
    if not streams:
        return []
    try:
        profile = recording_profile(tracks, options.profile)
    except CompareError as exc:
        notes.append(f"armatures not scored: {exc}")
        return []
    bones = moving_bones(profile)
    bone_truth = tracks.armatures.get("truth/armature")
    if bone_truth is None or not len(bone_truth):
        notes.append("no truth/armature in the recording: the variants are scored on markers only")
    scores = []
    for stream in streams:
        track = tracks.armatures[stream]
        markers = None
        if truth is not None:
            try:
                fk = armature_marker_track(track, profile)
                markers = pair(fk.stream, fk, truth, None, max_gap_ns)
            except (ValueError, CompareError) as exc:
                notes.append(f"{stream}: no marker score ({exc})")
        pos = ang = None
        if bone_truth is not None and len(bone_truth):
            try:
                pos, ang = bone_errors(track, bone_truth, bones, max_gap_ns)
            except ValueError as exc:
                notes.append(f"{stream}: no bone score ({exc})")
        scores.append(VariantScore(variant_label(tracks, stream), stream, markers, bones, pos, ang))
    return scores


def score_recording(recording: Path, truth: str) -> dict:
    """Marker, tip, curve and bone errors of one recording against `truth` ("footage" or "sim"), for the demo's
    summary (bones only against the virtual truth: footage has no bone poses)."""
    result = run_compare([recording], CompareOptions(truth=truth))
    if result.main is None:
        return {"pairs": 0, "notes": result.notes}
    s = result.main.summary()
    out = {"pairs": s["pairs"], "marker_rmse_mm": s["markers"]["rmse"], "marker_p95_mm": s["markers"]["p95"],
           "tip_rmse_mm": s["tip"]["rmse"], "curve_mean_mm": s["curve_mean"]["mean"],
           "bins": {name: {"n": b["frames"], "marker_rmse_mm": b["rmse"]} for name, b in result.bins.items()}}
    bones = [v.summary() for v in result.variants if v.bone_position_mm is not None
             and v.stream in ("reprocessed/armature", "armature")]
    if bones:
        out["bone_position_rmse_mm"] = bones[0]["bone_position_mm"]["rmse"]
        out["bone_orientation_rmse_deg"] = bones[0]["bone_orientation_deg"]["rmse"]
    return out
