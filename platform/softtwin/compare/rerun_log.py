"""The comparison's errors as Rerun time series, beside what `softtwin view` shows.

Written to an .rrd of the same application, on the view's `message_publish_time` timeline
(the header stamp, which is what the comparison pairs on) under `/signals/error/<robot>/compare`,
the subtree of the blueprint's "marker error" tab; the recording id is the session id, so
opening this file together with the view's .rrd of the same recording merges them.
"""

from __future__ import annotations

from pathlib import Path

from softtwin.compare.run import CompareResult


def _slug(label: str) -> str:
    return "control" if label.startswith("control") else "reconstruction"


def log_errors(result: CompareResult, path: Path, recording_id: str | None = None) -> int:
    """Write the errors of every comparison; returns the number of rows logged."""
    # lazy: pulls in rerun
    import rerun as rr

    # lazy: pulls in PIL, pyarrow, rerun
    from softtwin.view.blueprint import APP_ID, build_blueprint

    rec = rr.RecordingStream(APP_ID, recording_id=recording_id) if recording_id else rr.RecordingStream(APP_ID)
    rec.save(str(path), default_blueprint=build_blueprint())
    rows = 0
    try:
        for c in result.comparisons:
            if not len(c.t_ns):
                continue
            base = f"/signals/error/{result.robot}/compare/{_slug(c.label)}"
            time = [rr.TimeColumn("message_publish_time", timestamp=c.t_ns.astype("datetime64[ns]"))]
            rec.log(f"{base}/markers", rr.SeriesLines.from_fields(
                names=[f"{c.label}: marker {i}" for i in c.marker_ids]), static=True)
            rec.send_columns(f"{base}/markers", indexes=time,
                             columns=rr.Scalars.columns(scalars=c.marker_error_mm))
            for name, values in (("tip", c.tip_error_mm), ("curve_mean", c.curve_mean_mm),
                                 ("curve_max", c.curve_max_mm)):
                rec.log(f"{base}/{name}", rr.SeriesLines.from_fields(names=[f"{c.label}: {name} (mm)"]), static=True)
                rec.send_columns(f"{base}/{name}", indexes=time, columns=rr.Scalars.columns(scalars=values))
            rows += len(c.t_ns)
    finally:
        rec.flush()
        rec.disconnect()
    return rows
