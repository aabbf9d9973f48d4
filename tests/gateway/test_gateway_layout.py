"""The learnt payload layout reads exactly what the decoder reads, and nothing that differs elsewhere;
the flat-float JSON encoder of the hot path writes the same bytes as the array one and refuses the same."""

from __future__ import annotations

import numpy as np
import pytest

from softtwin.gateway.coords import PoseError, unity_local_poses, unity_local_values
from softtwin.gateway.formats import armature_json, armature_json_values
from softtwin.gateway.layout import learn_layout
from softtwin.msgs import ARMATURE_POSE, SchemaRegistry, header

REG = SchemaRegistry.default()
CODEC = REG.codec(ARMATURE_POSE)
NAMES = ["base", "b1", "b2"]


def _msg(rng, t_ns: int, names=NAMES, frame: str = "base") -> dict:
    n = len(names)
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return {"header": header(t_ns, frame), "bone_names": list(names), "parent_indices": [-1] + list(range(n - 1)),
            "relative_to_parent": False, "positions_mm": rng.normal(scale=20, size=3 * n),
            "orientations_xyzw": q.ravel(),
            "parameter_names": [f"p{i}" for i in range(2 * n)], "parameters": rng.normal(size=2 * n),
            "free_parameter_indices": [1, 3]}


def test_layout_reads_what_the_decoder_reads():
    rng = np.random.default_rng(3)
    first = CODEC.encode(_msg(rng, 1_760_000_000_123_456_789))
    layout = learn_layout(first, CODEC.decode(first))
    assert layout is not None
    for k in range(50):
        data = CODEC.encode(_msg(rng, 1_760_000_001_000_000_000 + k * 10_000_017))
        msg = CODEC.decode(data)
        sec, nanosec, p, q = layout.read(data)
        assert (sec, nanosec) == (msg["header"]["stamp"]["sec"], msg["header"]["stamp"]["nanosec"])
        assert list(p) == msg["positions_mm"].tolist() and list(q) == msg["orientations_xyzw"].tolist()
    nan = _msg(rng, 1_760_000_002_000_000_000)
    nan["positions_mm"][4] = np.nan
    assert np.isnan(layout.read(CODEC.encode(nan))[2][4]), "NaN is read as such: the converter refuses it"


@pytest.mark.parametrize("change", ["name", "frame", "parents", "relative", "bones", "parameter_name", "free"])
def test_layout_refuses_payloads_that_differ_outside_the_numbers(change):
    rng = np.random.default_rng(5)
    first = CODEC.encode(_msg(rng, 1_760_000_000_000_000_000))
    layout = learn_layout(first, CODEC.decode(first))
    m = _msg(rng, 1_760_000_000_010_000_000)
    if change == "name":
        m["bone_names"] = ["base", "b1", "bX"]  # same length: only the bytes differ
    elif change == "frame":
        m["header"]["frame_id"] = "bass"
    elif change == "parents":
        m["parent_indices"] = [-1, 0, 0]
    elif change == "relative":
        m["relative_to_parent"] = True
    elif change == "bones":
        m = _msg(rng, 1_760_000_000_010_000_000, names=NAMES + ["b3"])
    elif change == "parameter_name":
        m["parameter_names"][0] = "q0"
    else:
        m["free_parameter_indices"] = [1, 4]
    assert layout.read(CODEC.encode(m)) is None
    assert layout.read(first[:-1]) is None and layout.read(first + b"\0\0\0\0") is None


def test_no_layout_when_it_cannot_be_pinned_down():
    rng = np.random.default_rng(6)
    m = _msg(rng, 1_760_000_000_000_000_000)
    m["parameters"] = m["positions_mm"].copy()  # the positions' bytes twice in the payload
    m["parameter_names"] = [f"p{i}" for i in range(9)]
    data = CODEC.encode(m)
    assert learn_layout(data, CODEC.decode(data)) is None
    none = _msg(rng, 1_760_000_000_000_000_000, names=[])
    data = CODEC.encode(none)
    assert learn_layout(data, CODEC.decode(data)) is None


def test_flat_json_is_the_array_json_and_refuses_the_same():
    rng = np.random.default_rng(7)
    for k in range(200):
        m = _msg(rng, 0)
        values = unity_local_values(m["positions_mm"], m["orientations_xyzw"], m["parent_indices"], bool(k % 2))
        p, q = unity_local_poses(m["positions_mm"], m["orientations_xyzw"], m["parent_indices"], bool(k % 2))
        stamp = 1_760_000_000_000_000_000 + k
        assert armature_json_values(k, stamp, "r/base", tuple(NAMES), values) == \
            armature_json(k, stamp, "r/base", NAMES, p, q)
    good = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]
    for bad, what in [([float("nan")] + good[1:], "non-finite"), (good[:3] + [float("inf")] + good[4:], "non-finite"),
                      ([2e6] + good[1:], "beyond 1000 km"), (good[:6], "pose values"), ([], "pose values")]:
        with pytest.raises(PoseError, match=what):
            armature_json_values(0, 0, "f", ("a",), bad)
    with pytest.raises(PoseError, match="no bones"):
        armature_json_values(0, 0, "f", (), [])
    with pytest.raises(PoseError, match="unsigned 32-bit"):
        armature_json_values(0, -1, "f", ("a",), good)
