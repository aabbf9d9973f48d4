"""Training data for the state model: (pressure, strain) history -> curvature, from session recordings.

A session (`softtwin session`) samples the station and the camera synchronously at 10 Hz, so a
`sensors/raw` frame and the `camera/radius` measured in the frame taken with it share one host
stamp; they are paired by stamp (nearest within `tolerance_ns`). The target is curvature (1/mm),
not radius: it is finite for a straight actuator (STRAIGHT = curvature 0 is a valid target) and
smooth through it. Frames whose fit failed (NO_FIT, DEGENERATE) or that have no camera radius keep
their inputs (the recurrent model still has to see them to keep its state) but have no target.

Frames with NaN or missing channels are dropped and counted; a step of the board's sample counter
well beyond the usual one (more than MAX_LOST_SAMPLES lost, a reboot) or a new file starts a new
*piece*, a run over which the model's state is carried; the live stage resets its state at the
same places.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from softtwin import keys
from softtwin.errors import SofttwinError
from softtwin.mcapio.records import RecordingError
from softtwin.msgs import CURVATURE, SchemaRegistry, stamp_to_ns, type_from_encoding
from softtwin.replay.timeline import Timeline

INPUT_CHANNELS = ("pressure", "strain")
INPUT_UNITS = ("bar", "V")
STATUS_OK, STATUS_NO_FIT, STATUS_STRAIGHT, STATUS_DEGENERATE = 0, 1, 2, 3
NO_RADIUS = -1
"""Status of a frame with no camera radius at its stamp."""
MAX_LOST_SAMPLES = 5
"""Up to this many lost samples in a row (0.5 s at 10 Hz) the state is carried on (the model sees a
slightly longer step); more, or a counter that does not increase (a reboot), is a gap: reset."""


class DatasetError(SofttwinError, ValueError):
    """Recordings that cannot be turned into a dataset, said for a person."""


def target_of(message: dict) -> float:
    """Curvature (1/mm) of a Curvature message as a target: NaN unless OK or STRAIGHT."""
    status = int(message["status"])
    if status == STATUS_STRAIGHT:
        return 0.0
    if status == STATUS_OK:
        k = float(message["curvature_per_mm"])
        return k if np.isfinite(k) else float("nan")
    return float("nan")


@dataclass
class Series:
    """The paired samples of one recording, sorted by stamp (garbage frames already dropped)."""

    name: str
    t_ns: np.ndarray
    sample_index: np.ndarray
    inputs: np.ndarray
    """(N, 2): pressure (bar), strain (V)."""
    curvature_per_mm: np.ndarray
    """(N,) the camera's curvature, NaN where there is no valid target."""
    status: np.ndarray
    """(N,) the camera's Curvature status, NO_RADIUS where no radius was paired."""
    truth_per_mm: np.ndarray
    """(N,) the emulated plant's true curvature (truth/radius), NaN where absent."""
    piece: np.ndarray
    """(N,) run number: the state is carried within a run and reset between runs."""
    skipped: Counter = field(default_factory=Counter)

    def __len__(self) -> int:
        return len(self.t_ns)


def usual_step(sample_index: np.ndarray) -> int:
    """The board counter's usual step between consecutive frames (1, or e.g. 100 at 1 kHz / 10 Hz)."""
    d = np.diff(np.asarray(sample_index, dtype=np.int64))
    d = d[d > 0]
    return int(max(1, round(float(np.median(d))))) if len(d) else 1


def is_gap(step: int, usual: int) -> bool:
    """The rule the dataset and the live stage share: reset the state on this counter step."""
    return step <= 0 or step > (MAX_LOST_SAMPLES + 1.5) * usual


def _pair(t_ns: np.ndarray, other_t_ns: np.ndarray, tolerance_ns: int) -> np.ndarray:
    """Index into `other_t_ns` (sorted) of the nearest stamp within tolerance, -1 where none."""
    if len(other_t_ns) == 0:
        return np.full(len(t_ns), -1, dtype=np.intp)
    pos = np.clip(np.searchsorted(other_t_ns, t_ns), 1, len(other_t_ns) - 1) if len(other_t_ns) > 1 \
        else np.zeros(len(t_ns), dtype=np.intp)
    left = np.maximum(pos - 1, 0)
    near = np.where(np.abs(other_t_ns[left] - t_ns) <= np.abs(other_t_ns[pos] - t_ns), left, pos)
    return np.where(np.abs(other_t_ns[near] - t_ns) <= tolerance_ns, near, -1)


def _sorted_targets(messages: list[dict]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.array([stamp_to_ns(m["header"]["stamp"]) for m in messages], dtype=np.int64)
    k = np.array([target_of(m) for m in messages], dtype=np.float64)
    s = np.array([int(m["status"]) for m in messages], dtype=np.int16)
    order = np.argsort(t, kind="stable")
    return t[order], k[order], s[order]


def _inputs_of(message: dict, skipped: Counter) -> np.ndarray | None:
    """(pressure, strain) of a SensorFrame, None (counted in `skipped`) for a garbage frame."""
    names = list(message.get("channel_names") or [])
    values = np.asarray(message.get("values", ()), dtype=np.float64)
    try:
        cols = [names.index(c) for c in INPUT_CHANNELS]
    except ValueError:
        skipped["sensors/raw: missing pressure or strain channel"] += 1
        return None
    if len(values) != len(names):
        skipped["sensors/raw: values do not match the channel names"] += 1
        return None
    x = values[cols]
    if not np.isfinite(x).all():
        skipped["sensors/raw: NaN or infinite pressure/strain"] += 1
        return None
    return x


def series_from_messages(name: str, sensors: list[dict], radii: list[dict], truths: list[dict] = (),
                         tolerance_ns: int = 5_000_000) -> Series:
    """Pure: decoded `sensors/raw`, `camera/radius` and `truth/radius` messages -> a paired Series."""
    skipped: Counter = Counter()
    frames = sorted(((stamp_to_ns(m["header"]["stamp"]), int(m["sample_index"]), m) for m in sensors),
                    key=lambda f: f[0])
    all_idx = np.array([f[1] for f in frames], dtype=np.int64)
    usual = usual_step(all_idx)
    # pieces over every frame, garbage included, as the live stage sees them
    all_piece = np.concatenate([[0], np.cumsum([is_gap(int(d), usual) for d in np.diff(all_idx)])]) \
        if len(frames) else np.zeros(0, dtype=np.int64)
    rows = []
    for (t, idx, m), p in zip(frames, all_piece):
        x = _inputs_of(m, skipped)
        if x is not None:
            rows.append((t, idx, int(p), x[0], x[1]))
    t_ns = np.array([r[0] for r in rows], dtype=np.int64)
    sample_index = np.array([r[1] for r in rows], dtype=np.int64)
    piece = np.array([r[2] for r in rows], dtype=np.int64)
    inputs = np.array([r[3:] for r in rows], dtype=np.float64).reshape(-1, 2)

    rt, rk, rs = _sorted_targets(list(radii))
    j = _pair(t_ns, rt, tolerance_ns)
    curvature = np.where(j >= 0, rk[np.maximum(j, 0)] if len(rk) else np.nan, np.nan)
    status = np.where(j >= 0, rs[np.maximum(j, 0)] if len(rs) else NO_RADIUS, NO_RADIUS).astype(np.int16)
    tt, tk, _ = _sorted_targets(list(truths))
    jt = _pair(t_ns, tt, tolerance_ns)
    truth = np.where(jt >= 0, tk[np.maximum(jt, 0)] if len(tk) else np.nan, np.nan)
    return Series(name, t_ns, sample_index, inputs, curvature.astype(np.float64), status,
                  truth.astype(np.float64), piece, skipped)


def load_series(path: Path, robot: str | None = None, tolerance_ns: int = 5_000_000) -> Series:
    """Read one recording (a file or a split session) into a Series; errors are DatasetError."""
    path = Path(path)
    if not path.exists():
        raise DatasetError(f"{path}: no such file")
    try:
        timeline = Timeline([path], include=("softtwin/**",))
    except RecordingError as exc:
        raise DatasetError(str(exc)) from None
    except Exception as exc:
        raise DatasetError(f"{path}: not a readable MCAP recording ({type(exc).__name__})") from None
    try:
        robots = sorted({p[0] for p in map(keys.parse_data_key, timeline.topics()) if p is not None
                         and p[1] == "sensors/raw"})
        if robot is None:
            if len(robots) > 1:
                raise DatasetError(f"{path}: several robots ({', '.join(robots)}): choose one with --robot")
            robot = robots[0] if robots else None
        if robot is None or robot not in robots:
            raise DatasetError(f"{path}: no sensors/raw stream" + (f" for robot {robot!r}" if robot else "")
                               + "; record a session with `softtwin session`")
        wanted = {keys.data_key(robot, s): s for s in ("sensors/raw", "camera/radius", "truth/radius")}
        registry = SchemaRegistry.default()
        got: dict[str, list[dict]] = {s: [] for s in wanted.values()}
        skipped: Counter = Counter()
        for sample in timeline.samples():
            stream = wanted.get(sample.key)
            if stream is None:
                continue
            try:
                type_name = type_from_encoding(sample.encoding)
                if stream != "sensors/raw" and type_name != CURVATURE:
                    raise ValueError(type_name)
                got[stream].append(registry.decode(type_name, sample.payload))
            except Exception:
                skipped[f"{stream}: undecodable"] += 1
    finally:
        timeline.close()
    if not got["camera/radius"]:
        raise DatasetError(f"{path}: no camera/radius stream for robot {robot!r} (the training target); "
                           "record the session with a camera (`softtwin session --camera sim`)")
    series = series_from_messages(path.name, got["sensors/raw"], got["camera/radius"], got["truth/radius"],
                                  tolerance_ns)
    series.skipped.update(skipped)
    return series
