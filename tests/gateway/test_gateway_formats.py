"""Wire formats: every payload complete JSON with finite numbers; the binary layout; the rate limit."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from softtwin.gateway.coords import PoseError, unity_local_poses
from softtwin.gateway.formats import (
    BIN_HEADER,
    armature_binary,
    armature_json,
    parse_binary,
    rig_json,
    status_json,
    topic,
)
from softtwin.gateway.ratelimit import LatestWins, RateLimitConfig

NAMES = ["base", "b1", "b2"]
PARENTS = [-1, 0, 1]


def _finite_everywhere(obj) -> bool:
    if isinstance(obj, float):
        return math.isfinite(obj)
    if isinstance(obj, dict):
        return all(_finite_everywhere(v) for v in obj.values())
    if isinstance(obj, list):
        return all(_finite_everywhere(v) for v in obj)
    return True


def _strict_loads(data: bytes):
    def refuse(name):
        raise ValueError(f"non-standard JSON constant {name}")
    return json.loads(data.decode("utf-8"), parse_constant=refuse)


def test_armature_json_has_the_protocol_fields():
    p = np.array([[0.0, 0, 0], [0, 0, 0.015], [0, 0.001, 0.017]])
    q = np.array([[0, 0, 0, 1.0]] * 3)
    doc = _strict_loads(armature_json(7, 1_718_000_000_250_000_000, "f1/base", NAMES, p, q))
    assert doc["header"] == {"seq": 7, "stamp": {"secs": 1_718_000_000, "nsecs": 250_000_000}, "frame_id": "f1/base"}
    assert doc["name"] == NAMES
    assert doc["poses"][2] == {"position": {"x": 0.0, "y": 0.001, "z": 0.017},
                               "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}
    assert set(doc) == {"header", "name", "poses"}


def test_fuzz_random_poses_with_nan_and_inf_are_refused_or_valid_json():
    """Random poses, a third of them poisoned: every payload that comes out parses strictly, has finite
    numbers and one pose per name; every poisoned pose is refused with a PoseError (none slips through)."""
    rng = np.random.default_rng(5)
    sent = refused = poisoned = 0
    bad_values = [float("nan"), float("inf"), -float("inf")]
    for i in range(600):
        n = int(rng.integers(1, 12))
        parents = [-1] + [int(rng.integers(0, k)) for k in range(1, n)]
        p = rng.normal(scale=50.0, size=(n, 3))
        q = rng.normal(size=(n, 4))
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        bad = i % 3 == 0
        if bad:
            poisoned += 1
            target = p if rng.random() < 0.5 else q
            target.flat[int(rng.integers(0, target.size))] = bad_values[(i // 3) % 3]
        names = [f"bone_{k:02d}" for k in range(n)]
        try:
            up, uq = unity_local_poses(p, q, parents, relative_to_parent=bool(i % 2))
            data = armature_json(i, 1_700_000_000_000_000_000 + i, "r/base", names, up, uq)
            binary = armature_binary(i, 1_700_000_000_000_000_000 + i, up, uq)
        except PoseError:
            refused += 1
            assert bad, f"a valid pose was refused (case {i})"
            continue
        assert not bad, f"a poisoned pose was sent (case {i})"
        doc = _strict_loads(data)
        assert _finite_everywhere(doc)
        assert len(doc["name"]) == len(doc["poses"]) == n
        back = parse_binary(binary)
        assert back.seq == i and back.positions_m.shape == (n, 3)
        np.testing.assert_allclose(back.positions_m, up, atol=1e-6)
        sent += 1
    assert refused == poisoned and sent == 600 - poisoned


@pytest.mark.parametrize("p, q, names, match", [
    (np.zeros((2, 3)), np.tile([0, 0, 0, 1.0], (3, 1)), NAMES, "names but"),
    (np.zeros((3, 3)), np.tile([0, 0, 0, 1.0], (3, 1)), NAMES[:2], "names but"),
    (np.full((3, 3), np.nan), np.tile([0, 0, 0, 1.0], (3, 1)), NAMES, "non-finite"),
    (np.full((3, 3), 1e9), np.tile([0, 0, 0, 1.0], (3, 1)), NAMES, "beyond"),
    (np.zeros((0, 3)), np.zeros((0, 4)), [], "no bones"),
])
def test_inconsistent_poses_are_refused_by_the_encoders(p, q, names, match):
    with pytest.raises(PoseError, match=match):
        armature_json(0, 0, "f", names, p, q)


def test_a_stamp_beyond_u32_seconds_is_refused():
    with pytest.raises(PoseError, match="32-bit"):
        armature_json(0, -1, "f", ["a"], np.zeros((1, 3)), np.array([[0, 0, 0, 1.0]]))
    with pytest.raises(PoseError, match="32-bit"):
        armature_binary(0, (1 << 32) * 1_000_000_000, np.zeros((1, 3)), np.array([[0, 0, 0, 1.0]]))


def test_binary_layout_is_20_plus_28_bytes_per_bone_little_endian():
    p = np.array([[0.5, -0.25, 1.0], [0, 0, 0.017]])
    q = np.array([[0, 0, 0, 1.0], [0.0436, 0, 0, 0.999]])
    data = armature_binary(0x01020304, 1_718_000_000_250_000_000, p, q)
    assert len(data) == 20 + 28 * 2 and BIN_HEADER.size == 20
    assert data[:4] == b"STP1" and data[4:8] == bytes([4, 3, 2, 1])
    assert int.from_bytes(data[8:12], "little") == 1_718_000_000
    assert int.from_bytes(data[12:16], "little") == 250_000_000
    assert int.from_bytes(data[16:18], "little") == 2 and data[18:20] == b"\0\0"
    np.testing.assert_array_equal(np.frombuffer(data[20:48], "<f4"), np.array([0.5, -0.25, 1.0, 0, 0, 0, 1.0], "<f4"))


@pytest.mark.parametrize("data, match", [
    (b"", "shorter"), (b"XXXX" + bytes(16), "magic"),
    (BIN_HEADER.pack(b"STP1", 0, 0, 0, 2, 0) + bytes(28), "bytes for 2"),
])
def test_garbage_binary_is_refused_by_the_parser(data, match):
    with pytest.raises(ValueError, match=match):
        parse_binary(data)


def test_rig_and_status_payloads():
    rest = np.zeros((3, 3)), np.tile([0, 0, 0, 1.0], (3, 1))
    doc = _strict_loads(rig_json("f1", "bellows-finger", NAMES, PARENTS, *rest,
                                 {"format": "glb", "path": "/rig/f1.glb", "sha256": "ab", "vertices": 10}))
    assert doc["parent"] == PARENTS and doc["pose_space"] == "parent" and doc["units"] == "m"
    assert doc["coordinates"] == "unity-left-handed-y-up" and len(doc["rest"]) == 3
    with pytest.raises(PoseError):
        rig_json("f1", "p", NAMES, [-1], *rest, {})
    st = _strict_loads(status_json("f1", False, "host-1", 5))
    assert st == {"robot": "f1", "state": "offline", "gateway": "host-1", "stamp_ns": 5}
    assert topic("f1", "armature/bin") == "softtwin/f1/armature/bin"
    with pytest.raises(ValueError):
        topic("f1", "#")


def test_latest_wins_holds_one_item_and_replaces_it():
    lim = LatestWins(RateLimitConfig(10.0))  # 100 ms slots
    assert lim.offer("a", 1, 0.0) == 1
    assert lim.offer("a", 2, 0.01) is None
    assert lim.offer("a", 3, 0.05) is None  # replaces 2
    assert lim.offer("b", 9, 0.05) == 9  # another key has its own slot
    assert lim.take_due(0.09) == []
    assert lim.next_due_s() == pytest.approx(0.1)
    assert lim.take_due(0.1) == [("a", 3)]
    assert lim.superseded("a") == 1 and lim.superseded("b") == 0
    assert lim.take_due(0.5) == [] and lim.next_due_s() is None
    assert lim.offer("a", 4, 0.5) == 4  # the slot has passed: straight through


def test_no_limit_and_invalid_rates():
    lim = LatestWins(RateLimitConfig(0.0))
    assert [lim.offer("a", i, 0.0) for i in range(3)] == [0, 1, 2]
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="max-rate"):
            RateLimitConfig(bad)


def test_rig_assets_rest_pose_is_local_unity_and_the_glb_is_the_profiles():
    from softtwin.gateway.rig_assets import rig_assets
    from softtwin.profiles import load_profile
    from softtwin.skin.gltf import rig_from_glb_bytes

    profile = load_profile("bellows-finger")
    assets = rig_assets(profile, vertices=2000)
    s = [b.rest_s_mm for b in profile.bones]
    # bones at (rest_s, 0, 0) in the base frame, identity orientation: each is its parent's offset along +x,
    # which is Unity +Z, in metres
    expected = [[0.0, 0.0, s[0] * 1e-3]] + [[0.0, 0.0, (s[i] - s[profile.parent_indices[i]]) * 1e-3]
                                           for i in range(1, len(s))]
    np.testing.assert_allclose(assets.rest_positions_m, expected, atol=1e-9)
    np.testing.assert_allclose(assets.rest_quaternions, np.tile([0, 0, 0, 1.0], (len(s), 1)), atol=1e-12)
    doc = _strict_loads(assets.rig_payload("f1"))
    assert doc["mesh"]["path"] == "/rig/f1.glb" and doc["mesh"]["vertices"] == assets.vertices
    rig = rig_from_glb_bytes(assets.glb)
    assert list(rig.bone_names) == doc["name"] == profile.bone_names and list(rig.parents) == doc["parent"]
