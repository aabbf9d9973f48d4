"""The WebXR page in headless Chromium, fed by a WebSocketFanout with the gateway's real payloads."""

from __future__ import annotations

import json

import numpy as np
import pytest
from headset_helpers import FingerPoses, assert_bones_match, bones_differ, chromium_page, decode_png, mesh_region_change

from softtwin.gateway.rig_assets import rig_assets
from softtwin.gateway.websocket import WebSocketFanout

ROBOT = "f1"
ARM = f"softtwin/{ROBOT}/armature"


@pytest.fixture(scope="module")
def finger():
    return FingerPoses()


@pytest.fixture
def served(finger):
    assets = rig_assets(finger.profile, vertices=4000)
    fanout = WebSocketFanout("127.0.0.1", 0, None, {assets.glb_path(ROBOT): assets.glb})
    port = fanout.start()
    fanout.publish(f"softtwin/{ROBOT}/rig", assets.rig_payload(ROBOT), retain=True)
    fanout.publish(f"softtwin/{ROBOT}/status", json.dumps({"robot": ROBOT, "state": "online", "gateway": "test",
                                                           "stamp_ns": 1}), retain=True)
    yield fanout, f"http://127.0.0.1:{port}"
    fanout.close()


def _publish_sweep(fanout, finger, seqs, curls) -> None:
    for seq, curl in zip(seqs, curls):
        fanout.publish(ARM, finger.armature_payload(float(curl), seq))


def _settle(page, seq: int) -> None:
    """Wait until the page has the message `seq` and has rendered a frame with it."""
    page.wait_for_function(f"window.softtwinStats.lastSeq === {seq}", timeout=20_000)
    applied = page.evaluate("window.softtwinStats.applied")
    page.wait_for_function(f"window.softtwinStats.applied >= {applied + 2}", timeout=20_000)


def test_page_connects_counts_poses_and_the_mesh_moves(served, finger):
    fanout, url = served
    with chromium_page() as page:
        page.goto(url + "/?alpha=1")
        page.wait_for_function("window.softtwinStats && window.softtwinStats.connected", timeout=20_000)
        page.wait_for_function("window.softtwinStats.rigLoaded", timeout=30_000)
        stats = page.evaluate("window.softtwinStats")
        assert stats["robot"] == ROBOT and stats["bones"] == len(finger.names)
        assert stats["gatewayState"] == "online"
        assert stats["xrMode"] in ("immersive-ar", "immersive-vr", "inline")

        _publish_sweep(fanout, finger, range(1, 21), np.zeros(20))
        _settle(page, 20)
        bones_a = page.evaluate("window.softtwinBones()")
        assert_bones_match(bones_a, finger.gltf_local(0.0))
        shot_a = decode_png(page.screenshot())

        curls = np.linspace(0.0, 1.2, 30)
        _publish_sweep(fanout, finger, range(21, 51), curls)
        _settle(page, 50)
        bones_b = page.evaluate("window.softtwinBones()")
        shot_b = decode_png(page.screenshot())
        stats = page.evaluate("window.softtwinStats")

        assert 2 <= stats["poses"] <= 50 and stats["badMessages"] == 0 and stats["unknownBones"] == 0
        assert stats["lastStampNs"] == str(1_718_000_000_250_000_000 + 50)
        assert bones_differ(bones_a, bones_b)
        assert_bones_match(bones_b, finger.gltf_local(1.2))
        changed, pixels_a, pixels_b = mesh_region_change(shot_a, shot_b)
        assert pixels_a > 2000 and pixels_b > 2000, "the mesh is not drawn"
        assert changed > 0.05, f"only {changed:.1%} of the mesh region changed between the screenshots"
        assert not page.errors, page.errors


def test_interpolation_moves_a_fraction_per_frame(served, finger):
    """alpha=0.2: after a step of pose the bones approach the target over several frames (not a snap),
    then reach it."""
    fanout, url = served
    with chromium_page() as page:
        page.goto(url + "/?alpha=0.2")
        page.wait_for_function("window.softtwinStats && window.softtwinStats.rigLoaded", timeout=30_000)
        fanout.publish(ARM, finger.armature_payload(0.0, 1))
        page.wait_for_function("window.softtwinStats.lastSeq === 1", timeout=20_000)
        tip = finger.names[-1]
        target = finger.gltf_local(1.0)[tip][1]
        read = f"[window.softtwinStats.applied, window.softtwinBones()[{json.dumps(tip)}].q]"

        def error(q) -> float:
            q = np.asarray(q)
            return float(min(np.abs(q - target).max(), np.abs(q + target).max()))

        fanout.publish(ARM, finger.armature_payload(1.0, 2))
        page.wait_for_function("window.softtwinStats.lastSeq === 2", timeout=20_000)
        applied0, q0 = page.evaluate(read)
        page.wait_for_function(f"window.softtwinStats.applied >= {applied0 + 3}", timeout=20_000)
        _, q1 = page.evaluate(read)
        assert 1e-4 < error(q1) < error(q0), "three frames after a new pose: not part of the way there"
        page.wait_for_function(f"(() => {{ const q = {read}[1]; const t = {json.dumps(target.tolist())};"
                               " return Math.min(Math.max(...q.map((v, i) => Math.abs(v - t[i]))),"
                               " Math.max(...q.map((v, i) => Math.abs(v + t[i])))) < 1e-4; })()",
                               timeout=20_000)


def test_conversion_and_interpolation_in_the_page(served):
    """twin.js against numbers worked out by hand: a quarter turn about each Unity axis lands on the
    glTF axis the protocol names, and stepToward moves a fixed fraction."""
    _, url = served
    with chromium_page() as page:
        page.goto(url + "/")
        page.wait_for_function("window.softtwinStats !== undefined", timeout=20_000)
        out = page.evaluate("""async () => {
            const twin = await import('./twin.js');
            const THREE = await import('three');
            const s = Math.SQRT1_2;
            const pose = (o) => ({position: {x: 0.001, y: 0.002, z: 0.003}, orientation: o});
            const conv = [ {x: s, y: 0, z: 0, w: s}, {x: 0, y: s, z: 0, w: s}, {x: 0, y: 0, z: s, w: s} ]
                .map((o) => twin.unityPoseToGltf(pose(o)));
            const bone = new THREE.Object3D();
            const target = {p: [1, 0, 0], q: [0, 0, Math.sin(0.5), Math.cos(0.5)]};
            twin.stepToward(bone, target, 0.25, THREE);
            const one = bone.position.x;
            twin.stepToward(bone, target, 0.25, THREE);
            let bad = null;
            try { twin.parseArmature({header: {seq: 1, stamp: {secs: 1, nsecs: 0}}, name: ['a'], poses: []}); }
            catch (e) { bad = e.message; }
            return {conv, one, two: bone.position.x, bad};
        }""")
    s = np.sqrt(0.5)
    # positions: Unity (ux, uy, uz) -> glTF (uz, -ux, uy). Rotations: Unity x is softtwin -y, y is z,
    # z is x, and a left-handed frame turns the other way, so a turn about +x_u is one about +y.
    expected = [([0.003, -0.001, 0.002], [0.0, s, 0.0, s]),   # about Unity x (= -y) -> about glTF +y
                ([0.003, -0.001, 0.002], [0.0, 0.0, -s, s]),  # about Unity y (= z) -> about glTF -z
                ([0.003, -0.001, 0.002], [-s, 0.0, 0.0, s])]  # about Unity z (= x) -> about glTF -x
    for got, (p, q) in zip(out["conv"], expected):
        assert np.allclose(got["p"], p) and np.allclose(got["q"], q), (got, p, q)
    assert out["one"] == pytest.approx(0.25) and out["two"] == pytest.approx(0.4375)
    assert "one length" in out["bad"]


def test_bad_messages_are_counted_and_the_page_keeps_going(served, finger):
    fanout, url = served
    with chromium_page() as page:
        page.goto(url + "/?alpha=1")
        page.wait_for_function("window.softtwinStats && window.softtwinStats.rigLoaded", timeout=30_000)
        fanout.publish(ARM, json.dumps({"header": {"seq": 1, "stamp": {"secs": 1, "nsecs": 0}}, "name": ["base"],
                                        "poses": []}))
        fanout.publish("softtwin/f1/armature/x", '"unrelated"')
        page.wait_for_function("window.softtwinStats.badMessages === 1", timeout=20_000)
        fanout.publish(ARM, json.dumps({"header": {"seq": 2}, "name": ["base"],
                                        "poses": [{"position": {"x": 0}, "orientation": {}}]}))
        page.wait_for_function("window.softtwinStats.badMessages === 2", timeout=20_000)
        fanout.publish(ARM, finger.armature_payload(0.7, 3))
        _settle(page, 3)
        assert_bones_match(page.evaluate("window.softtwinBones()"), finger.gltf_local(0.7))
        assert page.evaluate("window.softtwinStats.poses") == 1


def test_page_frames_the_whole_bending_range(served, finger):
    """The rig message carries the box the body covers over its bending range; the page frames it, so the
    finger stays inside the page straight and fully bent (the tip used to leave the top when it bent)."""
    from headset_helpers import mesh_mask

    from softtwin.profiles.framing import bending_range

    fanout, url = served
    full = bending_range(finger.profile).max_bend_rad
    with chromium_page() as page:
        page.goto(url + "/?alpha=1")
        page.wait_for_function("window.softtwinStats && window.softtwinStats.rigLoaded", timeout=30_000)
        seq = 0
        for curl in (0.0, full):
            _publish_sweep(fanout, finger, range(seq + 1, seq + 11), np.full(10, curl))
            seq += 10
            _settle(page, seq)
            mask = mesh_mask(decode_png(page.screenshot()))
            ys, xs = np.nonzero(mask)
            h, w = mask.shape
            assert mask.sum() > 1000, f"curl {curl:.2f}: the mesh is not drawn"
            assert xs.min() > 2 and xs.max() < w - 3 and ys.min() > 40 and ys.max() < h - 3, \
                (curl, xs.min(), xs.max(), ys.min(), ys.max(), w, h)
        assert not page.errors, page.errors
