"""The string-array caches must never return stale names."""

import numpy as np

from softtwin.msgs import SchemaRegistry

T = "softtwin_msgs/msg/SensorFrame"


def frame(names, units, source="sim"):
    return {"header": {"stamp": {"sec": 1, "nanosec": 2}, "frame_id": "f"}, "source": source,
            "sample_index": 3, "channel_names": names, "units": units, "values": np.arange(len(names), dtype=float)}


def test_changed_names_of_the_same_length_are_not_reused():
    reg = SchemaRegistry.default()
    a = [f"s{i}.r" for i in range(8)]
    b = [f"s{i}.g" for i in range(8)]
    for names in (a, a, b, a, tuple(b), b):
        for source in ("", "x", "xy", "xyz"):  # shifts the alignment of the arrays
            msg = frame(list(names), ["count"] * 8, source)
            data = reg.encode(T, msg)
            back = reg.decode(T, data)
            assert back["channel_names"] == list(names)
            assert back["units"] == ["count"] * 8
            fresh = SchemaRegistry(reg_paths(reg)).encode(T, msg)
            assert fresh == data


def test_decoded_lists_are_independent_copies():
    reg = SchemaRegistry.default()
    data = reg.encode(T, frame([f"c{i}" for i in range(5)], ["V"] * 5))
    first = reg.decode(T, data)
    first["channel_names"].append("mutated")
    assert reg.decode(T, data)["channel_names"] == [f"c{i}" for i in range(5)]


def reg_paths(reg):
    from softtwin.msgs import schemas_root
    return [schemas_root()]


def test_streams_of_one_type_alternating_keep_their_own_names():
    """`sensors/raw` and `truth/state` are both SensorFrames: their names alternate message by message,
    more name sets than the cache holds included, and a list changed in place is seen."""
    reg = SchemaRegistry.default()
    sets = [[f"n{k}.{i}" for i in range(4 + k)] for k in range(11)]
    mutable = [f"m{i}" for i in range(6)]
    for _ in range(3):
        for names in (*sets, mutable, sets[0], mutable):
            msg = frame(names, ["u"] * len(names))
            data = reg.encode(T, msg)
            assert data == SchemaRegistry(reg_paths(reg)).encode(T, msg)  # a fresh one: nothing cached
            assert reg.decode(T, data)["channel_names"] == names
        mutable[2] = mutable[2] + "x"
