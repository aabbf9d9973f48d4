"""`softtwin view` draws footage/markers_mm in 3D; a malformed one is skipped, not fatal."""

import numpy as np
import rerun as rr

from softtwin.msgs import SchemaRegistry, header, zenoh_encoding
from softtwin.replay.timeline import ReplaySample
from softtwin.view.convert import Converter
from st_helpers import rrd_rows


def test_footage_markers_mm_in_the_3d_view(tmp_path):
    reg = SchemaRegistry.default()
    t = "softtwin_msgs/msg/MarkerSet"
    good = {"header": header(5, "base"), "source": "footage", "units": "mm", "dims": 3,
            "ids": np.arange(6, dtype=np.uint32), "positions": np.arange(18, dtype=np.float64),
            "confidence": np.zeros(0, np.float32)}
    bad = {**good, "positions": np.arange(17, dtype=np.float64)}
    rec = rr.RecordingStream("test")
    rec.save(str(tmp_path / "f.rrd"))
    conv = Converter(rec)
    for i, m in enumerate((good, good, bad)):
        conv.add(i, ReplaySample(i + 1, i + 1, "softtwin/f1/footage/markers_mm", reg.encode(t, m), zenoh_encoding(t),
                                 None))
    conv.flush()
    rec.flush()
    assert conv.stats.logged["/world/f1/footage/markers_mm"] == 2
    assert conv.stats.skipped["malformed footage/markers_mm"] == 1
    rec.disconnect()
    temporal, _static, columns = rrd_rows(tmp_path / "f.rrd")
    assert temporal["/world/f1/footage/markers_mm"] == 2
    assert "Points3D:positions" in columns["/world/f1/footage/markers_mm"]
