"""`softtwin dataset --from FILE.mcap...`: a calibration dataset from recorded sessions (the I/O shell).

Reads each recording's ``sensors/raw``, ``footage/markers_mm`` (or, for a virtual session,
``truth/markers`` with ``labels="truth"``) and ``actuator/setpoint``, pairs them with
:func:`softtwin.footage.labels.pair_labels` and writes the same rows as the virtual
dataset (:mod:`softtwin.model.dataset`), plus each row's configuration and session, and the
provenance in ``meta``: the source files (sha256, session id), the camera model's sha256,
``labels`` and the pairing counts per reason.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict
from pathlib import Path

import numpy as np

from softtwin import keys
from softtwin.camera.model import model_from_session
from softtwin.footage.labels import REASONS, PairingConfig, Strip, configuration_of, pair_labels, sensor_outliers
from softtwin.mcapio.records import RecordingError
from softtwin.model.dataset import Dataset, DatasetError
from softtwin.msgs import SchemaRegistry, stamp_to_ns, type_from_encoding
from softtwin.replay.timeline import Timeline

LABEL_STREAMS = {"footage": "footage/markers_mm", "truth": "truth/markers"}


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _read(path: Path, robot: str | None, label_stream: str):
    """(robot, session metadata, attachments, sensors (t, values, names), labels (t, ids, points), set points)."""
    if not path.is_file():
        raise DatasetError(f"{path}: no such file")
    try:
        timeline = Timeline([path], include=("softtwin/**",))
    except RecordingError as exc:
        raise DatasetError(str(exc)) from None
    except Exception as exc:  # noqa: BLE001 - not MCAP at all
        raise DatasetError(f"{path}: not a readable MCAP recording ({type(exc).__name__}); "
                           f"if it was cut short, run `softtwin recover {path}` first") from None
    try:
        topics = timeline.topics()
        robots = sorted({p[0] for t in topics if (p := keys.parse_data_key(t)) and p[1] == "sensors/raw"})
        if robot is None:
            if len(robots) != 1:
                raise DatasetError(f"{path}: " + ("no sensors/raw stream" if not robots else
                                                  f"several robots ({', '.join(robots)}): choose one with --robot"))
            robot = robots[0]
        elif robot not in robots:
            raise DatasetError(f"{path}: no softtwin/{robot}/sensors/raw (robots: {', '.join(robots) or 'none'})")
        want = {keys.data_key(robot, s): s for s in ("sensors/raw", label_stream, "actuator/setpoint",
                                                     "footage/markers")}
        present = {want[t] for t in topics if t in want}
        if label_stream not in present:
            if label_stream == "footage/markers_mm":
                hint = ("its footage is in pixels only (no camera model when recorded)" if "footage/markers" in present
                        else "it has no footage channel")
                raise DatasetError(f"{path}: no footage/markers_mm to label from: {hint}; record the session with a "
                                   f"camera (softtwin session --profile bellows-finger [--camera-model CAM.json])")
            raise DatasetError(f"{path}: no {label_stream} (only a session on the virtual rig has virtual truth)")
        registry = SchemaRegistry.default()
        sensors_t, sensors_v, names = [], [], None
        lab_t, lab_ids, lab_p = [], [], []
        sp_t, sp_i = [], []
        undecodable = 0
        for sample in timeline.samples():
            stream = want.get(sample.key)
            if stream is None or stream == "footage/markers":
                continue
            try:
                msg = registry.decode(type_from_encoding(sample.encoding), sample.payload)
                t = stamp_to_ns(msg["header"]["stamp"])
                if stream == "sensors/raw":
                    names = names or tuple(msg["channel_names"])
                    sensors_t.append(t)
                    sensors_v.append(np.asarray(msg["values"], dtype=np.float64))
                elif stream == "actuator/setpoint":
                    if int(msg["values"][2]) == 0:
                        sp_t.append(t)
                        sp_i.append(int(msg["sample_index"]))
                else:
                    dims = int(msg["dims"])
                    lab_t.append(t)
                    lab_ids.append(np.asarray(msg["ids"], dtype=np.int64))
                    lab_p.append(np.asarray(msg["positions"], dtype=np.float64).reshape(-1, dims)[:, :2])
            except Exception:  # noqa: BLE001 - counted, never fatal
                undecodable += 1
        return (robot, timeline.session_metadata(), timeline.attachments(),
                (np.asarray(sensors_t, dtype=np.int64), sensors_v, names),
                (np.asarray(lab_t, dtype=np.int64), lab_ids, lab_p), (np.asarray(sp_t), np.asarray(sp_i)), undecodable)
    finally:
        timeline.close()


def _track(t: np.ndarray, ids: list, pts: list, n_markers: int) -> tuple[np.ndarray, np.ndarray]:
    order = np.argsort(t, kind="stable")
    out = np.full((len(t), n_markers, 2), np.nan)
    for row, k in enumerate(order):
        keep = (ids[k] >= 0) & (ids[k] < n_markers)
        out[row, ids[k][keep]] = pts[k][keep]
    return t[order], out


def _camera_model_sha(attachments, session: dict) -> str | None:
    try:
        model = model_from_session(attachments, session)
    except ValueError:
        return None
    return None if model is None else hashlib.sha256(model.to_json().encode()).hexdigest()


def _target_names(profile) -> tuple[str, ...]:
    """The virtual dataset's column names (m0.x, m0.y, ...); made here, since sim imports model and not the reverse."""
    axes = "xyz"[: profile.markers.dims]
    return tuple(f"m{i}.{a}" for i in range(profile.markers.count) for a in axes)


def _unit_seed(session: dict) -> int | None:
    """The virtual print a calibration session ran on (its `calibration` metadata), None for a real rig."""
    try:
        unit = json.loads(session.get("calibration") or "{}").get("unit_seed")
    except (ValueError, AttributeError):
        return None
    return unit if isinstance(unit, int) and not isinstance(unit, bool) else None


def dataset_from_recordings(paths, profile, *, labels: str = "footage", robot: str | None = None,
                            config: PairingConfig | None = None) -> tuple[Dataset, dict]:
    """The dataset of the recordings `paths` and a report (counts per reason, per file)."""
    if labels not in LABEL_STREAMS:
        raise DatasetError(f"labels must be footage or truth, got {labels!r}")
    profile.require_bellows("a dataset from recordings")
    cfg = config or PairingConfig()
    nominal_strip = Strip.from_profile(profile)
    n_markers = profile.markers.count
    rows_x, rows_y, rows_cfg, rows_session = [], [], [], []
    sources, per_file = [], []
    totals = {"sensor_frames": 0, "kept": 0, **{r: 0 for r in REASONS}}
    camera_shas = set()
    units: set[int | None] = set()
    configuration_offset = 0
    for s_index, path in enumerate(Path(p) for p in paths):
        rbt, session, attachments, (st, sv, names), (lt, lids, lpts), (sp_t, sp_i), bad = _read(
            path, robot, LABEL_STREAMS[labels])
        recorded = session.get("profile")
        if recorded and recorded != profile.name:
            raise DatasetError(f"{path}: recorded with profile {recorded}, not {profile.name} (pass --profile "
                               f"{recorded}, or leave this file out)")
        if names is None or len(st) == 0:
            raise DatasetError(f"{path}: no sensor frames in sensors/raw")
        if list(names) != profile.sensors.channel_names:
            raise DatasetError(f"{path}: sensors/raw channels {list(names)[:4]}... are not {profile.name}'s "
                               f"{profile.sensors.channel_names[:4]}...")
        order = np.argsort(st, kind="stable")
        st = st[order]
        sv = np.asarray(sv)[order]
        ft, fp = _track(lt, lids, lpts, n_markers)
        strip = Strip.measured(fp, nominal_strip)
        pairing = pair_labels(st, ft, fp, strip, cfg)
        pairing.reason[sensor_outliers(sv, profile.sensors.range_counts)] = "sensor_outlier"
        pairing.labels_mm[~pairing.kept] = np.nan
        counts = pairing.counts()
        # frames before the first set point belong to the first configuration's block
        config_of = np.maximum(configuration_of(st, sp_t, sp_i), 0) if len(sp_t) else np.zeros(len(st), dtype=np.int64)
        keep = pairing.kept
        rows_x.append(sv[keep])
        y = pairing.labels_mm[keep].reshape(-1, n_markers, 2)
        # a fixed marker (on the rigid base) never moves: its footage position is measurement noise only
        # (checked by `mis_ordered`); as a target its spread of hundredths of a mm would dominate the
        # network's per-column scaled error, so it gets this unit's measured rest position
        for i in profile.markers.fixed:
            y[:, i] = strip.base_rest_mm if i == 0 else (profile.markers.rest_s_mm[i], 0.0)
        rows_y.append(y.reshape(-1, n_markers * 2))
        rows_cfg.append(config_of[keep] + configuration_offset)
        rows_session.append(np.full(int(keep.sum()), s_index))
        configuration_offset += int(config_of.max()) + 1 if len(config_of) else 0
        units.add(_unit_seed(session))
        sha = _camera_model_sha(attachments, session)
        if sha is not None:
            camera_shas.add(sha)
        sources.append({"path": str(path.resolve()), "sha256": _sha256(path),
                        "session_id": session.get("session_id", ""),
                        "robot": rbt, "profile": recorded or "", "camera_model_sha256": sha,
                        "sensor_frames": int(len(st)), "label_frames": int(len(ft)),
                        "configurations": int(len(np.unique(config_of))), "undecodable": bad, "pairing": counts})
        per_file.append(counts)
        totals["sensor_frames"] += int(len(st))
        for k, v in counts.items():
            totals[k] += v
    report = {"totals": totals, "files": sources}
    if totals["kept"] == 0:
        dropped = ", ".join(f"{k} {totals[k]}" for k in REASONS)
        raise DatasetError(f"no frame kept of {totals['sensor_frames']} sensor frames ({dropped}); check "
                           f"--tolerance-ms and --max-speed, or the recording's footage")
    targets3 = np.concatenate(rows_y).reshape(-1, n_markers, 2)
    dims = profile.markers.dims
    targets = np.zeros((len(targets3), n_markers * dims))
    targets.reshape(-1, n_markers, dims)[:, :, :2] = targets3.reshape(-1, n_markers, 2)
    meta = {"generator": "softtwin.footage.dataset.dataset_from_recordings", "profile": profile.name,
            "robot_id": profile.robot_id, "labels": labels, "label_stream": LABEL_STREAMS[labels],
            "sources": sources, "camera_model_sha256": sorted(camera_shas),
            "pairing": {**asdict(cfg), "counts": totals},
            "units": {"inputs": "counts", "targets": "mm"},
            "fixed_markers": "markers.fixed of the profile take their rest positions (they never move)",
            "frame": "robot base frame: x along the actuator at rest, y toward the bending side",
            "rows": "one per kept sensor frame; `configuration` and `session` say where it was recorded"}
    if len(units) == 1 and None not in units:
        meta["unit_seed"] = units.pop()     # sessions of one virtual print: compare scores other prints apart
    ds = Dataset(inputs=np.concatenate(rows_x), targets=targets, input_names=tuple(profile.sensors.channel_names),
                 target_names=_target_names(profile), meta=meta,
                 configuration=np.concatenate(rows_cfg).astype(np.int64),
                 session=np.concatenate(rows_session).astype(np.int64))
    return ds, report
