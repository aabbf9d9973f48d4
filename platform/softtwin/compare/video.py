"""Ground truth from a video file that has no stamps (footage filmed beside a recording).

Each frame goes through the same `footage` core as live frames (red markers, ordered and
tracked, then cut with the bending plane by the camera model: mm in the base frame with the
profile's ids). Frame times come from the container (seconds from the video's start); the
offset to the recording is given (`--video-offset`) or estimated from the motion
(`--auto-offset`). Recording time of a frame = first reconstruction stamp + offset + frame time.
"""

from __future__ import annotations

import numpy as np
from tqdm import tqdm

from softtwin.compare.align import estimate_offset, motion_signal
from softtwin.compare.control import recording_profile
from softtwin.compare.tracks import CompareError, MarkerTrack, RecordingTracks, marker_track
from softtwin.msgs import header

VIDEO_STREAM = "video/markers_mm"


def _camera_model(options, tracks: RecordingTracks):
    # lazy: pulls in cv2
    from softtwin.camera.model import CameraModel, model_from_session

    try:
        if options.camera_model is not None:
            return CameraModel.load(options.camera_model), str(options.camera_model)
        attachments = [(name, "", data) for name, data in tracks.attachments.items()]
        model = model_from_session(attachments, tracks.session)
    except ValueError as exc:
        raise CompareError(f"camera model: {exc}") from None
    return model, "the recording" if model is not None else None


def read_video_markers(path, camera_model, profile, progress: bool = False):
    """(frame times s, markers px per frame, markers mm per frame (or None), capture stats)."""
    # lazy: pulls in cv2
    from softtwin.camera.capture import CaptureError, CaptureStats, open_video, quiet_video_logs, video_frames
    from softtwin.footage.stage import FootageCore, MmConfig

    quiet_video_logs()
    try:
        cap, _raw = open_video(path)
    except CaptureError as exc:
        raise CompareError(str(exc)) from None
    core = FootageCore(camera_model=camera_model, mm=MmConfig.from_profile(profile) if camera_model else None)
    stats = CaptureStats()
    px_t, px, mm_t, mm_ids, mm_pts = [], [], [], [], []
    bar = tqdm(unit="frame", desc="compare: video", leave=False, disable=not progress, mininterval=0.5)
    try:
        for frame in video_frames(cap, 0, stats):
            bar.update(1)
            out = core.step({"header": header(frame.t_ns, "camera"), "data": frame.jpeg})
            if out is None:
                continue
            m = out["footage/markers"]
            p = np.asarray(m["positions"], dtype=np.float64).reshape(-1, 2)
            if len(p) == profile.markers.count:
                px_t.append(frame.t_ns)
                px.append(p)
            mm = out.get("footage/markers_mm")
            if mm is not None:
                mm_t.append(frame.t_ns)
                mm_ids.append(np.asarray(mm["ids"], dtype=np.int64))
                mm_pts.append(np.asarray(mm["positions"], dtype=np.float64).reshape(-1, 3))
    finally:
        bar.close()
        cap.release()
    counters = {"frames": stats.frames, "corrupt": stats.corrupt, "expected": stats.expected,
                "ended_early": stats.ended_early, "with_markers": core.counters.out,
                "without_markers": core.counters.no_markers, "undecodable": core.counters.undecodable}
    mm_track = marker_track(VIDEO_STREAM, mm_t, mm_ids, mm_pts) if mm_t else None
    return np.asarray(px_t, dtype=np.int64), (np.stack(px) if px else np.zeros((0, 0, 2))), mm_track, counters


def video_truth(options, tracks: RecordingTracks, pred: MarkerTrack, result, say=lambda _m: None,
                progress: bool = False) -> MarkerTrack | None:
    """The video's markers in mm on the recording's time base, or None (with notes) if impossible."""
    profile = recording_profile(tracks, options.profile)
    model, model_from = _camera_model(options, tracks)
    if model is None:
        result.notes.append("no camera model (none given with --camera-model, none recorded): video markers stay in "
                            "pixels, so no errors in mm; the offset can still be estimated")
    else:
        say(f"compare: camera model from {model_from}")
    px_t, px, mm_track, counters = read_video_markers(options.video, model, profile, progress)
    result.video_frames = {"path": str(options.video), **counters}
    if counters["ended_early"]:
        result.notes.append(f"the video ended early: {counters['frames']} of {counters['expected']} frames read")
    if counters["corrupt"]:
        result.notes.append(f"{counters['corrupt']} corrupt video frames skipped")
    if counters["frames"] == 0:
        result.notes.append(f"{options.video}: no frame could be read")
        return None
    if counters["with_markers"] == 0:
        result.notes.append(f"no markers found in any of the {counters['frames']} video frames")
        return None
    t0_ns = int(pred.t_ns[0])
    if options.video_offset_s is not None:
        offset_s = float(options.video_offset_s)
    elif options.auto_offset:
        if mm_track is not None and len(mm_track) >= 4:
            q_t, q_pts = mm_track.t_ns / 1e9, mm_track.points_mm
        elif len(px_t) >= 4:
            q_t, q_pts = px_t / 1e9, px
        else:
            result.notes.append("too few video frames with every marker to estimate the offset")
            return None
        ref_t = (pred.t_ns - t0_ns) / 1e9
        try:
            est = estimate_offset(ref_t, motion_signal(ref_t, pred.points_mm), q_t, motion_signal(q_t, q_pts),
                                  max_lag_s=options.max_offset_s)
        except ValueError as exc:
            result.notes.append(f"no offset estimate: {exc}")
            return None
        result.offset = est
        offset_s = est.offset_s
        say(f"compare: video offset {offset_s:.4f} s (correlation {est.correlation:.3f})")
        if est.correlation < 0.5:
            result.notes.append(f"the motion correlates poorly at the estimated offset ({est.correlation:.2f}): "
                                "the offset may be wrong; give --video-offset if you know it")
        elif np.isfinite(est.runner_up) and est.runner_up > 0.9 * est.correlation:
            result.notes.append(f"the offset is ambiguous: another lag correlates almost as well "
                                f"({est.runner_up:.2f} vs {est.correlation:.2f})")
    else:
        offset_s = 0.0
        result.notes.append("no --video-offset or --auto-offset: the video is assumed to start at the first "
                            "reconstruction stamp")
    result.video_offset_s = offset_s
    if mm_track is None:
        return None
    shift = t0_ns + int(round(offset_s * 1e9))
    return MarkerTrack(VIDEO_STREAM, mm_track.t_ns + shift, mm_track.ids, mm_track.points_mm)
