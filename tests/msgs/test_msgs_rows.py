"""Arrays of uniform scalar messages (Point[], ColorRGBA[]) from an (n, k) numpy array: the bytes of
the per-element path and of mcap_ros2, with the same refusals."""

from __future__ import annotations

import numpy as np
import pytest
from mcap_ros2._dynamic import serialize_dynamic

from softtwin import msgs
from softtwin.msgs import MessageError


def _marker(points, colors) -> dict:
    return {"header": msgs.header(1_700_000_000_123_456_789, "f1/base_link"), "ns": "mesh", "id": 3, "type": 11,
            "pose": {"orientation": {"w": 1.0}}, "scale": {"x": 1.0, "y": 1.0, "z": 1.0},
            "color": {"r": 0.5, "g": 0.5, "b": 0.5, "a": 1.0}, "points": points, "colors": colors}


def _as_dicts(rows: np.ndarray, names: str) -> list[dict]:
    return [dict(zip(names, map(float, r))) for r in rows]


@pytest.mark.parametrize("n", [0, 1, 2, 7, 300])
@pytest.mark.parametrize("ns_text", ["", "m", "mesh_"])
def test_rows_match_the_per_element_path_and_mcap_ros2(registry, helpers, n, ns_text):
    rng = np.random.default_rng(n)
    points = rng.normal(size=(n, 3))
    colors = rng.random((n, 4)).astype(np.float32)
    fast = _marker(points, colors)
    fast["ns"] = ns_text  # shifts the alignment phase of what follows
    slow = dict(fast, points=_as_dicts(points, "xyz"), colors=_as_dicts(colors, "rgba"))
    data = registry.encode(msgs.MARKER, fast)
    assert data == registry.encode(msgs.MARKER, slow)
    ref = serialize_dynamic(msgs.MARKER, registry.schema_text(msgs.MARKER))[msgs.MARKER]
    assert data == ref(helpers.to_plain(slow))
    back = registry.decode(msgs.MARKER, data)
    assert np.array_equal(np.array([[p["x"], p["y"], p["z"]] for p in back["points"]]).reshape(n, 3), points)


def test_rows_inside_an_array_of_markers(registry):
    pts = np.arange(12, dtype=np.float64).reshape(4, 3)
    fast = {"markers": [_marker(pts, np.zeros((0, 4), np.float32)), _marker(pts[:1], np.ones((1, 4)))]}
    slow = {"markers": [dict(m, points=_as_dicts(m["points"], "xyz"), colors=_as_dicts(m["colors"], "rgba"))
                        for m in fast["markers"]]}
    assert registry.encode(msgs.MARKER_ARRAY, fast) == registry.encode(msgs.MARKER_ARRAY, slow)


@pytest.mark.parametrize("bad, words", [
    (np.zeros((3, 2)), "(n, 3)"),
    (np.zeros(9), "(n, 3)"),
    (np.zeros((3, 3), dtype="<U2"), "dtype"),
    (np.zeros((2, 3, 1)), "(n, 3)"),
])
def test_rows_refusals_name_the_field(registry, bad, words):
    with pytest.raises(MessageError) as info:
        registry.encode(msgs.MARKER, _marker(bad, []))
    assert "points" in str(info.value) and words in str(info.value)
