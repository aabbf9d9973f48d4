"""The constant-curvature armature: bones on the arc in closed form, straight and failed fits,
malformed Curvature messages counted, impossible bone layouts refused."""

import math

import numpy as np
import pytest

from softtwin.msgs import ARMATURE_POSE, CURVATURE, SchemaRegistry, header
from softtwin.profiles import load_profile
from softtwin.shape.armature import quaternion_x_axis
from softtwin.shape.constant_curvature import (
    CURVATURE_PARAMETER,
    STATUS_DEGENERATE,
    STATUS_NO_FIT,
    STATUS_OK,
    STATUS_STRAIGHT,
    ArcConfig,
    ArcCore,
    ConstantCurvatureArmature,
    ConstantCurvatureError,
    arc_points,
)

PROFILE = load_profile("flex-finger")
S0, L = PROFILE.actuator.arc_start_mm, PROFILE.actuator.chamber_length_mm   # 10, 100 mm


def curvature_msg(status=STATUS_OK, k=0.0, radius=0.0, t_ns=1_700_000_000_123_456_789):
    return {"header": header(t_ns, "camera"), "source": "camera", "status": status, "radius_mm": radius,
            "curvature_per_mm": k, "residual_mm": 0.0, "point_count": 0, "centre_px": np.zeros(0)}


@pytest.fixture()
def core():
    return ArcCore.from_profile(PROFILE)


@pytest.mark.parametrize("k", [0.03, 0.01, 1e-3, 1e-9, -0.02, 0.062])
def test_chamber_end_and_tip_in_closed_form(k):
    pos, quat = ConstantCurvatureArmature(ArcConfig.from_profile(PROFILE)).pose(k)
    names = PROFILE.bone_names
    # seg_10's head is 90 mm along the chamber, the tip bone's head is the chamber's end (u = L)
    for bone, u in (("seg_10", 90.0), ("tip", L)):
        x, y = pos[names.index(bone), :2]
        assert x == pytest.approx(S0 + math.sin(k * u) / k, abs=1e-9)
        # (1 - cos(k u)) / k, written as 2 sin^2(k u / 2) / k: no cancellation at tiny k
        assert y == pytest.approx(2.0 * math.sin(0.5 * k * u) ** 2 / k, abs=1e-9)
        if abs(k) > 1e-6:
            assert y == pytest.approx((1.0 - math.cos(k * u)) / k, abs=1e-9)
        theta = 2.0 * math.atan2(quat[names.index(bone), 2], quat[names.index(bone), 3])
        assert theta == pytest.approx(k * u, abs=1e-12)
    assert np.allclose(pos[:, 2], 0.0) and np.allclose(np.linalg.norm(quat, axis=1), 1.0)


def test_every_segment_head_on_the_circle():
    k = 0.025
    pos, quat = ConstantCurvatureArmature(ArcConfig.from_profile(PROFILE)).pose(k)
    centre = np.array([S0, 1.0 / k])
    heads = pos[1:-1, :2]
    assert np.allclose(np.linalg.norm(heads - centre, axis=1), 1.0 / k, atol=1e-9)
    # each bone's x axis is the circle's tangent: perpendicular to the radius through its head
    tangents = quaternion_x_axis(quat[1:-1])[:, :2]
    assert np.allclose(np.einsum("ij,ij->i", tangents, heads - centre), 0.0, atol=1e-9)


def test_base_is_fixed_and_zero_curvature_is_the_bind_pose():
    arm = ConstantCurvatureArmature(ArcConfig.from_profile(PROFILE))
    rest = np.array([[b.rest_s_mm, 0.0, 0.0] for b in PROFILE.bones])
    pos0, quat0 = arm.pose(0.0)
    assert np.array_equal(pos0, rest) and np.array_equal(quat0, np.tile([0.0, 0.0, 0.0, 1.0], (12, 1)))
    pos, quat = arm.pose(0.03)
    assert np.array_equal(pos[0], [0.0, 0.0, 0.0]) and np.array_equal(quat[0], [0.0, 0.0, 0.0, 1.0])
    assert np.allclose(pos[1], [S0, 0.0, 0.0])              # the chamber starts at the base's end


def test_arc_points_stable_at_zero():
    u = np.linspace(0, 100, 11)
    assert np.allclose(arc_points(0.0, u), np.stack((u, np.zeros_like(u)), 1))
    # y = k u^2 / 2 to first order: 5e-9 mm at 100 mm for k = 1e-12 / mm
    assert np.allclose(arc_points(1e-12, u), np.stack((u, 0.5e-12 * u * u), 1), rtol=1e-9, atol=1e-15)


def test_full_turn_refused():
    arm = ConstantCurvatureArmature(ArcConfig.from_profile(PROFILE))
    with pytest.raises(ConstantCurvatureError, match="full turn"):
        arm.pose(2 * math.pi / L * 1.01)
    with pytest.raises(ConstantCurvatureError, match="not finite"):
        arm.pose(float("nan"))


def test_ok_message_gives_the_pose_with_the_stamp(core):
    msg = curvature_msg(STATUS_OK, k=0.02, radius=50.0)
    out = core.step(msg)
    assert out["header"]["stamp"] == msg["header"]["stamp"] and out["header"]["frame_id"] == "base"
    assert out["bone_names"] == PROFILE.bone_names and out["parent_indices"] == PROFILE.parent_indices
    pos = out["positions_mm"].reshape(-1, 3)
    # the tip bone's head is the chamber's end (k L = 2 rad); its 8 mm run along the end tangent
    assert pos[-1, 0] == pytest.approx(S0 + math.sin(2.0) / 0.02)
    assert pos[-1, 1] == pytest.approx((1 - math.cos(2.0)) / 0.02)
    names = out["parameter_names"]
    assert len(names) == len(out["parameters"]) == 12 * 7 + 1 and names[-1] == CURVATURE_PARAMETER
    assert out["parameters"][out["free_parameter_indices"][0]] == 0.02
    assert names[7] == "seg_01.x_mm" and out["parameters"][7] == pos[1, 0]
    # the message encodes as an ArmaturePose
    reg = SchemaRegistry.default()
    back = reg.decode(ARMATURE_POSE, reg.encode(ARMATURE_POSE, out))
    assert np.allclose(np.asarray(back["positions_mm"]), out["positions_mm"])
    assert core.outcome_counts["ok"] == 1


def test_decoded_curvature_message(core):
    reg = SchemaRegistry.default()
    msg = reg.decode(CURVATURE, reg.encode(CURVATURE, curvature_msg(STATUS_OK, k=0.01, radius=100.0)))
    out = core.step(msg)
    assert out["positions_mm"].reshape(-1, 3)[-1, 0] == pytest.approx(S0 + math.sin(1.0) / 0.01)


def test_radius_only_and_straight(core):
    a = core.step(curvature_msg(STATUS_OK, k=0.0, radius=40.0))
    b = core.step(curvature_msg(STATUS_OK, k=1 / 40.0, radius=40.0))
    assert np.allclose(a["positions_mm"], b["positions_mm"])
    s = core.step(curvature_msg(STATUS_STRAIGHT))
    rest = np.array([[bn.rest_s_mm, 0.0, 0.0] for bn in PROFILE.bones]).ravel()
    assert np.allclose(s["positions_mm"], rest) and core.outcome_counts["straight"] == 1


def test_failed_fits_give_no_output_and_are_counted(core):
    assert core.step(curvature_msg(STATUS_NO_FIT, k=0.02, radius=50.0)) is None
    assert core.step(curvature_msg(STATUS_DEGENERATE)) is None
    assert core.step(curvature_msg(STATUS_NO_FIT)) is None
    assert core.outcome_counts == {"ok": 0, "straight": 0, "no_fit": 2, "degenerate": 1, "rejected": 0}


@pytest.mark.parametrize("msg", [
    {},
    {"status": STATUS_OK},
    {**curvature_msg(), "status": 9},
    {**curvature_msg(), "curvature_per_mm": float("nan")},
    {**curvature_msg(), "curvature_per_mm": float("inf")},
    {**curvature_msg(), "curvature_per_mm": 1.0},              # a full turn in 6 mm
    {**curvature_msg(), "curvature_per_mm": "a lot"},          # not a number at all
    {**curvature_msg(), "header": None},
    {**curvature_msg(), "status": None},
])
def test_malformed_messages_rejected_not_raised(core, msg):
    assert core.step(msg) is None
    assert core.outcome_counts["rejected"] == 1


def test_layouts_refused():
    with pytest.raises(ConstantCurvatureError, match="not a single-chamber"):
        ArcConfig.from_profile(load_profile("bellows-finger"))
    good = ArcConfig.from_profile(PROFILE)
    with pytest.raises(ConstantCurvatureError, match="rigid but lies inside"):
        ArcConfig(good.bone_names, good.parents, good.bone_rest_s_mm, (True,) * 12, 10.0, 100.0)
    with pytest.raises(ConstantCurvatureError, match="outside the chamber"):
        ArcConfig(good.bone_names, good.parents, good.bone_rest_s_mm, (False,) * 12, 10.0, 100.0)
    with pytest.raises(ConstantCurvatureError, match="one entry per bone"):
        ArcConfig(good.bone_names[:3], good.parents, good.bone_rest_s_mm, good.bone_rigid, 10.0, 100.0)
    with pytest.raises(ConstantCurvatureError, match="positive length"):
        ArcConfig(good.bone_names, good.parents, good.bone_rest_s_mm, good.bone_rigid, 10.0, 0.0)


def test_rigid_bone_past_the_end_follows_the_end_tangent():
    g = ArcConfig.from_profile(PROFILE)
    cfg = ArcConfig(g.bone_names + ("nail",), g.parents + (11,), g.bone_rest_s_mm + (115.0,), g.bone_rigid + (True,),
                    g.arc_start_mm, g.arc_length_mm)
    k = 0.02
    pos, quat = ConstantCurvatureArmature(cfg).pose(k)
    end = np.array([S0 + math.sin(k * L) / k, (1 - math.cos(k * L)) / k])
    assert np.allclose(pos[-1, :2], end + 5.0 * np.array([math.cos(k * L), math.sin(k * L)]))
    assert np.allclose(quat[-1], quat[-2])
