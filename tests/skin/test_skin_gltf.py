"""glTF 2.0 binary export and import of rigs, and clear errors on files that are not rigs."""

import json
import struct

import numpy as np
import pytest

from softtwin.profiles import load_profile
from softtwin.shape import ArmatureSolver, pose_matrices
from softtwin.skin import GltfError, LinearBlendSkinning, bellows_rig, export_glb, import_glb
from softtwin.skin.gltf import rig_from_glb_bytes, rig_to_glb_bytes


@pytest.fixture(scope="module")
def profile():
    return load_profile("bellows-finger")


@pytest.fixture(scope="module")
def rig(profile):
    return bellows_rig(profile, 10_000)


@pytest.fixture(scope="module")
def glb(rig):
    return rig_to_glb_bytes(rig)


def split_glb(data):
    _, _, total = struct.unpack_from("<4sII", data, 0)
    jlen, _ = struct.unpack_from("<II", data, 12)
    doc = json.loads(data[20:20 + jlen])
    blen, _ = struct.unpack_from("<II", data, 20 + jlen)
    return doc, data[28 + jlen:28 + jlen + blen]


def make_glb(doc, blob=b""):
    js = json.dumps(doc).encode()
    js += b" " * (-len(js) % 4)
    blob = bytes(blob) + b"\0" * (-len(blob) % 4)
    chunks = struct.pack("<II", len(js), 0x4E4F534A) + js
    if blob:
        chunks += struct.pack("<II", len(blob), 0x004E4942) + blob
    return struct.pack("<4sII", b"glTF", 2, 12 + len(chunks)) + chunks


def random_pose(profile, seed):
    core = ArmatureSolver(profile)
    rng = np.random.default_rng(seed)
    pos, quat = core.pose_from_free(np.cumsum(rng.uniform(-0.1, 0.45, 6)))
    pos = pos + rng.normal(0, 1.0, pos.shape)
    return pose_matrices(pos, quat)


def test_export_import_gives_the_same_skinned_vertices(rig, glb, profile, tmp_path):
    path = export_glb(rig, tmp_path / "finger.glb")
    back = import_glb(path)
    assert back.bone_names == rig.bone_names and back.parents == rig.parents
    assert back.n_vertices == rig.n_vertices
    np.testing.assert_array_equal(back.triangles, rig.triangles)
    np.testing.assert_array_equal(back.joints, rig.joints)
    np.testing.assert_allclose(back.weights, rig.weights, atol=1e-7)
    np.testing.assert_allclose(back.rest_positions_mm, rig.rest_positions_mm, atol=1e-4)
    np.testing.assert_allclose(back.inverse_bind, rig.inverse_bind, atol=1e-4)
    for seed in range(3):
        pose = random_pose(profile, seed)
        a = LinearBlendSkinning(rig).deform(pose)
        b = LinearBlendSkinning(back).deform(pose)
        np.testing.assert_allclose(b, a, atol=1e-3)


def test_file_is_metres_y_up_with_a_joint_hierarchy(glb, rig):
    doc, blob = split_glb(glb)
    assert doc["asset"]["version"] == "2.0"
    prim = doc["meshes"][0]["primitives"][0]
    assert set(prim["attributes"]) == {"POSITION", "NORMAL", "JOINTS_0", "WEIGHTS_0"}
    pos_acc = doc["accessors"][prim["attributes"]["POSITION"]]
    np.testing.assert_allclose(pos_acc["max"], [0.110, 0.0, 0.008], atol=1e-6)
    np.testing.assert_allclose(pos_acc["min"], [0.0, -0.018, -0.008], atol=1e-6)
    skin = doc["skins"][0]
    joints = [doc["nodes"][j] for j in skin["joints"]]
    assert [n["name"] for n in joints] == list(rig.bone_names)
    # each bone a child of its parent, bind pose as local offsets along the actuator (metres)
    for i, p in enumerate(rig.parents):
        if p >= 0:
            assert skin["joints"][i] in doc["nodes"][skin["joints"][p]]["children"]
    np.testing.assert_allclose(joints[2]["translation"], [0.017, 0.0, 0.0], atol=1e-9)
    mesh_nodes = [n for n in doc["nodes"] if "mesh" in n]
    assert mesh_nodes[0]["skin"] == 0 and "translation" not in mesh_nodes[0]
    assert len(glb) % 4 == 0 and struct.unpack_from("<I", glb, 8)[0] == len(glb)


def test_axis_conversion_round_trips(rig, profile):
    # softtwin (x, y, z) -> glTF (-z... ): a quarter turn about glTF's Y
    c = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    data = rig_to_glb_bytes(rig, axes=c)
    doc, _ = split_glb(data)
    acc = doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"]]
    np.testing.assert_allclose(acc["min"][0], -0.008, atol=1e-6)           # glTF x = -softtwin z
    np.testing.assert_allclose(acc["max"][2], 0.0, atol=1e-6)              # glTF z = softtwin x
    back = rig_from_glb_bytes(data, axes=c)
    pose = random_pose(profile, 7)
    np.testing.assert_allclose(LinearBlendSkinning(back).deform(pose), LinearBlendSkinning(rig).deform(pose), atol=1e-3)
    with pytest.raises(ValueError, match="proper rotation"):
        rig_to_glb_bytes(rig, axes=np.diag([1.0, 1.0, -1.0]))


def handmade_quad():
    """A 4-vertex, 2-bone skinned quad written the way other exporters do: one interleaved
    buffer view (position + normalised ubyte weights + ubyte joints), node matrices, no IBMs."""
    pos = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float32)
    joints = np.array([[0, 1, 0, 0], [1, 0, 0, 0], [1, 0, 0, 0], [0, 0, 0, 0]], np.uint8)
    weights = np.array([[128, 127, 0, 0], [255, 0, 0, 0], [255, 0, 0, 0], [255, 0, 0, 0]], np.uint8)
    stride = 12 + 4 + 4
    inter = bytearray()
    for p, w, j in zip(pos, weights, joints):
        inter += p.tobytes() + w.tobytes() + j.tobytes()
    idx = np.array([0, 1, 2, 0, 2, 3], np.uint16).tobytes()
    blob = bytes(inter) + idx
    doc = {
        "asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0, 1]}],
        "nodes": [{"name": "quad", "mesh": 0, "skin": 0},
                  {"name": "root", "children": [2]},
                  {"name": "arm", "matrix": [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0.5, 0, 0, 1]}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "WEIGHTS_0": 1, "JOINTS_0": 2}, "indices": 3}]}],
        "skins": [{"joints": [1, 2]}],
        "accessors": [
            {"bufferView": 0, "byteOffset": 0, "componentType": 5126, "count": 4, "type": "VEC3",
             "min": [0, 0, 0], "max": [1, 1, 0]},
            {"bufferView": 0, "byteOffset": 12, "componentType": 5121, "normalized": True, "count": 4, "type": "VEC4"},
            {"bufferView": 0, "byteOffset": 16, "componentType": 5121, "count": 4, "type": "VEC4"},
            {"bufferView": 1, "componentType": 5123, "count": 6, "type": "SCALAR"}],
        "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": len(inter), "byteStride": stride},
                        {"buffer": 0, "byteOffset": len(inter), "byteLength": len(idx)}],
        "buffers": [{"byteLength": len(blob)}],
    }
    return doc, blob


def test_imports_a_foreign_layout():
    doc, blob = handmade_quad()
    rig = rig_from_glb_bytes(make_glb(doc, blob))
    assert rig.bone_names == ("root", "arm") and rig.parents == (-1, 0)
    np.testing.assert_allclose(rig.rest_positions_mm[2], [1000.0, 1000.0, 0.0])
    np.testing.assert_allclose(rig.weights.sum(axis=1), 1.0, atol=1e-6)
    assert rig.joints[1, 0] == 1 and rig.weights[1, 0] == 1.0
    assert rig.triangles.tolist() == [[0, 1, 2], [0, 2, 3]]
    np.testing.assert_allclose(rig.inverse_bind, np.tile(np.eye(4), (2, 1, 1)))


def test_random_bytes_are_refused():
    rng = np.random.default_rng(0)
    with pytest.raises(GltfError, match="not a glb"):
        rig_from_glb_bytes(rng.integers(0, 256, 4096, dtype=np.uint8).tobytes())
    with pytest.raises(GltfError, match="shorter than a glb header"):
        rig_from_glb_bytes(b"")


def test_truncated_file_is_refused(glb, tmp_path):
    for cut in (len(glb) // 2, 30, len(glb) - 1):
        with pytest.raises(GltfError, match="truncated"):
            rig_from_glb_bytes(glb[:cut])
    (tmp_path / "cut.glb").write_bytes(glb[:1000])
    with pytest.raises(GltfError, match=r"cut\.glb: truncated"):
        import_glb(tmp_path / "cut.glb")


def test_glb_without_skin_is_refused(glb):
    doc, blob = split_glb(glb)
    doc.pop("skins")
    doc["nodes"] = [{k: v for k, v in n.items() if k != "skin"} for n in doc["nodes"]]
    with pytest.raises(GltfError, match="no skin"):
        rig_from_glb_bytes(make_glb(doc, blob))
    doc, blob = split_glb(glb)
    attrs = doc["meshes"][0]["primitives"][0]["attributes"]
    del attrs["JOINTS_0"], attrs["WEIGHTS_0"]
    with pytest.raises(GltfError, match="not skinned"):
        rig_from_glb_bytes(make_glb(doc, blob))


def test_corrupt_structures_are_refused(glb, tmp_path):
    doc, blob = split_glb(glb)
    with pytest.raises(GltfError, match="missing"):
        rig_from_glb_bytes(make_glb(doc))                           # BIN chunk dropped
    bad = json.loads(json.dumps(doc))
    bad["bufferViews"][0]["byteLength"] = 12
    with pytest.raises(GltfError, match="past the end"):
        rig_from_glb_bytes(make_glb(bad, blob))
    bad = json.loads(json.dumps(doc))
    bad["asset"]["version"] = "1.0"
    with pytest.raises(GltfError, match="only 2.0"):
        rig_from_glb_bytes(make_glb(bad, blob))
    broken = bytearray(glb)
    broken[20:24] = b"{{{{"
    with pytest.raises(GltfError, match="JSON chunk does not parse"):
        rig_from_glb_bytes(bytes(broken))
    with pytest.raises(GltfError, match="cannot read"):
        import_glb(tmp_path / "missing.glb")
