"""A deliberately wrong reconstruction, to show what a broken calibration looks like.

The recorded sensor frames are run again through the recording's own network and shape
stage with the input channels shuffled (a fixed derangement: each channel fed into another
one's input, as if the sensor cable were plugged in wrong). The network's range guard is off
here so every frame gets its (wrong) prediction. A report shows it beside the real
reconstruction: if the two look alike, the comparison is not measuring anything.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from softtwin.compare.tracks import CompareError, MarkerTrack, RecordingTracks, SplineTrack, marker_track
from softtwin.msgs import stamp_to_ns
from softtwin.profiles import ProfileError, RobotProfile, load_profile


def derangement(n: int, seed: int = 0) -> np.ndarray:
    """A permutation of range(n) that moves every index (n >= 2)."""
    if n < 2:
        raise ValueError("shuffling needs at least 2 channels")
    rng = np.random.default_rng(seed)
    while True:
        p = rng.permutation(n)
        if (p != np.arange(n)).all():
            return p


@dataclass
class Control:
    markers: MarkerTrack
    splines: SplineTrack
    permutation: np.ndarray
    model_name: str


def recording_profile(tracks: RecordingTracks, profile: str | Path | None) -> RobotProfile:
    name = profile or tracks.session.get("profile")
    if not name:
        raise CompareError("the recording names no profile: give --profile")
    try:
        return load_profile(name)
    except ProfileError as exc:
        raise CompareError(str(exc)) from None


def recording_model(tracks: RecordingTracks, model: Path | None, folder: Path) -> tuple[Path, str]:
    """The ONNX model to use: the one given, else the one attached to the recording."""
    if model is not None:
        if not Path(model).is_file():
            raise CompareError(f"{model}: no such model file")
        return Path(model), Path(model).name
    onnx = [n for n in tracks.attachments if n.endswith(".onnx")]
    if not onnx:
        raise CompareError("the recording has no model attached: give --model for the shuffled control")
    path = folder / Path(onnx[0]).name
    path.write_bytes(tracks.attachments[onnx[0]])
    return path, onnx[0]


def shuffled_control(tracks: RecordingTracks, profile: RobotProfile, model: Path | None = None,
                     seed: int = 0, camera_model=None) -> Control:
    """`camera_model`: what a pixel model's markers are mapped to mm with (`--camera-model`)."""
    # lazy: pulls in onnxruntime, scipy
    from softtwin.model.ffnn_stage import FfnnConfig, FfnnCore
    from softtwin.shape.stage import ShapeCore

    if tracks.sensors is None or not tracks.sensors.messages:
        raise CompareError("no sensors/raw stream in the recording: the shuffled control needs the raw counts")
    with tempfile.TemporaryDirectory(prefix="softtwin-compare-") as tmp:
        path, name = recording_model(tracks, model, Path(tmp))
        try:
            config = replace(FfnnConfig.from_profile(profile, path, camera_model=camera_model), input_ranges=None)
            ffnn = FfnnCore(profile, config=config)
        except Exception as exc:
            raise CompareError(f"cannot load model {name}: {type(exc).__name__}: {exc}") from None
        shape = ShapeCore(profile)
        perm = derangement(len(ffnn.model_channels), seed)
        stamps, ids, pts, s_stamps, s_pts = [], [], [], [], []
        for msg in tracks.sensors.messages:
            values = np.asarray(msg["values"], dtype=np.float64)
            if len(values) != len(perm):
                continue
            out = ffnn.step({**msg, "values": values[perm]})
            if out is None:
                continue
            stamp = stamp_to_ns(out["header"]["stamp"])
            dims = int(out["dims"])
            p = np.asarray(out["positions"], dtype=np.float64).reshape(-1, dims)
            if dims == 2:
                p = np.column_stack([p, np.zeros(len(p))])
            stamps.append(stamp)
            ids.append(np.asarray(out["ids"], dtype=np.int64))
            pts.append(p)
            shaped = shape.step(out)
            if shaped is not None:
                sp = np.asarray(shaped["spline"]["points_mm"], dtype=np.float64).reshape(-1, dims)
                s_stamps.append(stamp)
                s_pts.append(sp if dims == 3 else np.column_stack([sp, np.zeros(len(sp))]))
    if not stamps:
        raise CompareError("the shuffled control produced no prediction")
    order = np.argsort(np.asarray(s_stamps, dtype=np.int64), kind="stable")
    splines = SplineTrack("control/spline", np.asarray(s_stamps, dtype=np.int64)[order], [s_pts[k] for k in order])
    return Control(marker_track("control/markers", stamps, ids, pts), splines, perm, name)
