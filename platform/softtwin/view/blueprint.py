"""The Rerun blueprint of `softtwin view`: 3D twin | (camera over time series).

The CLI builds it here in code; `viewers/rerun/softtwin.rbl` is the same blueprint saved
to a file (``python -m softtwin.view.blueprint viewers/rerun/softtwin.rbl``).
"""

from __future__ import annotations

import sys
from pathlib import Path

import rerun.blueprint as rrb

APP_ID = "softtwin"


def build_blueprint() -> rrb.Blueprint:
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="/world", name="twin (3D)"),
            rrb.Vertical(
                rrb.Spatial2DView(origin="/camera", name="camera"),
                rrb.Tabs(
                    rrb.TimeSeriesView(origin="/signals/sensors", name="sensors"),
                    rrb.TimeSeriesView(origin="/signals/error", name="marker error (mm)"),
                    rrb.TimeSeriesView(origin="/signals/diag", name="stage step time / latency (us)"),
                    rrb.TimeSeriesView(origin="/signals", name="all signals"),
                ),
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline="message_log_time"),
        collapse_panels=False,
    )


def save_blueprint(path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    build_blueprint().save(APP_ID, str(path))
    return path


if __name__ == "__main__":  # pragma: no cover
    print(save_blueprint(sys.argv[1] if len(sys.argv) > 1 else "viewers/rerun/softtwin.rbl"))
