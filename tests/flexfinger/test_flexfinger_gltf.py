"""The finger's rig through glTF (.glb): export, import, same skinned vertices; the gateway's
retained rig for the flex-finger profile; a truncated file refused."""

import json
import struct

import numpy as np
import pytest

from softtwin.gateway.rig_assets import rig_assets
from softtwin.profiles import load_profile
from softtwin.shape.armature import pose_matrices
from softtwin.shape.constant_curvature import ArcConfig, ConstantCurvatureArmature
from softtwin.skin import GltfError, LinearBlendSkinning, export_glb, import_glb
from softtwin.skin.flex_mesh import flex_rig
from softtwin.skin.gltf import rig_from_glb_bytes, rig_to_glb_bytes

PROFILE = load_profile("flex-finger")


@pytest.fixture(scope="module")
def rig():
    return flex_rig(PROFILE, 4_000)


def test_glb_round_trip_gives_the_same_skinned_vertices(rig, tmp_path):
    back = import_glb(export_glb(rig, tmp_path / "flex.glb"))
    assert back.bone_names == rig.bone_names and back.parents == rig.parents and back.n_vertices == rig.n_vertices
    np.testing.assert_array_equal(back.triangles, rig.triangles)
    np.testing.assert_array_equal(back.joints, rig.joints)
    np.testing.assert_allclose(back.weights, rig.weights, atol=1e-7)
    np.testing.assert_allclose(back.rest_positions_mm, rig.rest_positions_mm, atol=1e-4)
    np.testing.assert_allclose(back.inverse_bind, rig.inverse_bind, atol=1e-4)
    arm = ConstantCurvatureArmature(ArcConfig.from_profile(PROFILE))
    for k in (0.0, 0.012, 0.03):
        pose = pose_matrices(*arm.pose(k))
        np.testing.assert_allclose(LinearBlendSkinning(back).deform(pose), LinearBlendSkinning(rig).deform(pose),
                                   atol=1e-3)


def test_glb_is_metres_with_the_bone_hierarchy(rig):
    data = rig_to_glb_bytes(rig)
    jlen, _ = struct.unpack_from("<II", data, 12)
    doc = json.loads(data[20:20 + jlen])
    skin = doc["skins"][0]
    names = [doc["nodes"][j]["name"] for j in skin["joints"]]
    assert names == PROFILE.bone_names
    acc = doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"]]
    # glTF extent of the finger: 118 mm long, 16 mm deep, 20 mm wide, in metres (any axis order)
    extent = sorted(np.abs(np.subtract(acc["max"], acc["min"])).round(6))
    assert extent == pytest.approx([0.016, 0.020, 0.118], abs=1e-6)


def test_gateway_rig_assets_for_the_finger():
    assets = rig_assets(PROFILE, 2_000)
    assert assets.profile == "flex-finger" and assets.names == tuple(PROFILE.bone_names)
    assert assets.parents == tuple(PROFILE.parent_indices) and assets.vertices == flex_rig(PROFILE, 2_000).n_vertices
    assert rig_from_glb_bytes(assets.glb).bone_names == tuple(PROFILE.bone_names)
    payload = json.loads(assets.rig_payload("flex1"))
    assert payload["mesh"]["sha256"] == assets.sha256 and payload["mesh"]["path"] == "/rig/flex1.glb"


def test_truncated_finger_glb_refused(rig):
    data = rig_to_glb_bytes(rig)
    with pytest.raises(GltfError):
        rig_from_glb_bytes(data[: len(data) // 2])
