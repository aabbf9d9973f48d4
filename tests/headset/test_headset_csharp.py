"""The Unity client's C# against the gateway's real JSON: field names and nesting of the
[Serializable] classes (what JsonUtility needs), and, where mcs/mono exist, the engine-free C#
compiled and run: the rig-frame conversion against glTFast's import of the real .glb.

The MonoBehaviours need UnityEngine and M2Mqtt, which are not here: they are not compiled."""

from __future__ import annotations

import json
import re
import shutil
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest
from headset_helpers import FingerPoses

from softtwin.gateway.coords import unity_local_poses
from softtwin.gateway.formats import armature_json, status_json
from softtwin.gateway.rig_assets import rig_assets
from softtwin.skin.gltf import MM_TO_M, SOFTTWIN_TO_GLTF

SCRIPTS = Path(__file__).resolve().parents[2] / "viewers" / "unity" / "Scripts"
ENGINE_FREE = ("SofttwinMessages.cs", "SofttwinPoseMath.cs")

_CLASS = re.compile(r"\[Serializable\]\s*public\s+class\s+(\w+)\s*\{(.*?)\n    \}", re.S)
_FIELD = re.compile(r"^\s*public\s+([\w\[\]]+)\s+(\w+)\s*;", re.M)
_INTEGERS = {"int", "long", "uint", "ulong", "short", "ushort", "byte"}


def serializable_classes() -> dict[str, dict[str, str]]:
    text = (SCRIPTS / "SofttwinMessages.cs").read_text()
    classes = {name: dict((f, t) for t, f in _FIELD.findall(body)) for name, body in _CLASS.findall(text)}
    assert classes, "no [Serializable] classes found"
    return classes


def root_class(subscriber: str) -> str:
    found = re.findall(r"JsonUtility\.FromJson<(\w+)>", (SCRIPTS / subscriber).read_text())
    assert len(found) == 1, f"{subscriber} should parse exactly one message class"
    return found[0]


def check(value, cs_type: str, classes: dict, where: str) -> None:
    """Whether a JSON value parses into this C# type with JsonUtility (exact names, no surprises)."""
    if cs_type.endswith("[]"):
        assert isinstance(value, list), f"{where}: C# {cs_type}, JSON {type(value).__name__}"
        assert not cs_type[:-2].endswith("[]"), f"{where}: JsonUtility has no 2-D arrays"
        for i, item in enumerate(value):
            check(item, cs_type[:-2], classes, f"{where}[{i}]")
    elif cs_type in classes:
        assert isinstance(value, dict), f"{where}: C# class {cs_type}, JSON {type(value).__name__}"
        fields = classes[cs_type]
        assert set(fields) == set(value), (f"{where}: {cs_type} fields {sorted(fields)} != JSON keys {sorted(value)}"
                                           " (JsonUtility ignores extra keys and leaves missing ones unset)")
        for key, sub in value.items():
            check(sub, fields[key], classes, f"{where}.{key}")
    elif cs_type == "string":
        assert isinstance(value, str), f"{where}: C# string, JSON {value!r}"
    elif cs_type in ("float", "double"):
        assert isinstance(value, (int, float)) and not isinstance(value, bool) and np.isfinite(value), where
    elif cs_type in _INTEGERS:
        assert isinstance(value, int) and not isinstance(value, bool), f"{where}: C# {cs_type}, JSON {value!r}"
        limit = 2**31 if cs_type == "int" else 2**63
        assert -limit <= value < limit, f"{where}: {value} does not fit C# {cs_type}"
    elif cs_type == "bool":
        assert isinstance(value, bool), where
    else:
        raise AssertionError(f"{where}: C# type {cs_type} is not one the test knows")


@pytest.fixture(scope="module")
def finger():
    return FingerPoses()


@pytest.fixture(scope="module")
def assets(finger):
    return rig_assets(finger.profile, vertices=2000)


def test_armature_classes_match_the_gateway_json(finger):
    classes = serializable_classes()
    cls = root_class("SofttwinArmatureSubscriber.cs")
    for curl, seq in ((0.0, 1), (0.9, 2**32 - 1)):
        msg = json.loads(finger.armature_payload(curl, seq))
        check(msg, cls, classes, "armature")


def test_rig_and_status_classes_match_the_gateway_json(assets):
    classes = serializable_classes()
    check(json.loads(assets.rig_payload("f1")), root_class("SofttwinRigSubscriber.cs"), classes, "rig")
    for online in (True, False):
        check(json.loads(status_json("f1", online, "host-123", 1_718_000_000_250_000_000)), "StatusMsg", classes,
              "status")


def test_the_checker_catches_a_misspelt_or_mistyped_field(finger):
    """The check above can fail: a renamed key, a missing key and a wrong type are all caught."""
    classes = serializable_classes()
    msg = json.loads(finger.armature_payload(0.3, 5))
    renamed = json.loads(json.dumps(msg).replace('"frame_id"', '"frameId"'))
    with pytest.raises(AssertionError, match="frame_id"):
        check(renamed, "ArmatureMsg", classes, "armature")
    del msg["poses"][0]["orientation"]["w"]
    with pytest.raises(AssertionError, match="orientation"):
        check(msg, "ArmatureMsg", classes, "armature")
    with pytest.raises(AssertionError, match="C# string"):
        check({"robot": 1, "state": "online", "gateway": "g", "stamp_ns": 0}, "StatusMsg", classes, "status")


_HARNESS = r"""
using System;
using System.Globalization;
using Softtwin.Headset;

public static class Harness
{
    static PoseMsg Pose(float[] v)
    {
        return new PoseMsg { position = new PointMsg { x = v[0], y = v[1], z = v[2] },
                             orientation = new QuaternionMsg { x = v[3], y = v[4], z = v[5], w = v[6] } };
    }

    public static void Main()
    {
        var inv = CultureInfo.InvariantCulture;
        string line;
        while ((line = Console.ReadLine()) != null)
        {
            string[] parts = line.Split(' ');
            var v = new float[7];
            for (int i = 0; i < 7; i++) v[i] = float.Parse(parts[i], inv);
            string row = "";
            foreach (RigFrame f in new[] { RigFrame.GltfFast, RigFrame.GltfFlipZ, RigFrame.Protocol })
            {
                BonePose b = PoseMath.ToRigFrame(Pose(v), f);
                row += string.Format(inv, "{0:R} {1:R} {2:R} {3:R} {4:R} {5:R} {6:R} ",
                                     b.px, b.py, b.pz, b.qx, b.qy, b.qz, b.qw);
            }
            Console.WriteLine(row.Trim());
        }
        var good = new ArmatureMsg { header = new HeaderMsg { seq = 1, stamp = new TimeMsg(), frame_id = "f1/base" },
                                     name = new[] { "a", "b" },
                                     poses = new[] { Pose(new float[] { 0, 0, 0, 0, 0, 0, 1 }),
                                                     Pose(new float[] { 0, 0, 0, 0, 0, 0, 1 }) } };
        Console.WriteLine("good:" + (PoseMath.Problem(good) ?? "ok"));
        good.poses = new[] { good.poses[0] };
        Console.WriteLine("short:" + (PoseMath.Problem(good) ?? "ok"));
        good.poses = new[] { Pose(new float[] { float.NaN, 0, 0, 0, 0, 0, 1 }), good.poses[0] };
        Console.WriteLine("nan:" + (PoseMath.Problem(good) ?? "ok"));
        good.header = null;
        Console.WriteLine("noheader:" + (PoseMath.Problem(good) ?? "ok"));
        var rest = new[] { Pose(new float[] { 0, 0, 0, 0, 0, 0, 1 }), Pose(new float[] { 0, 0, 0.017f, 0, 0, 0, 1 }) };
        var rig = new RigMsg { robot = "f1", units = "m", coordinates = "unity-left-handed-y-up", pose_space = "parent",
                               name = new[] { "base", "tip" }, parent = new[] { -1, 0 }, rest = rest,
                               mesh = new MeshRefMsg { format = "glb", path = "/rig/f1.glb" } };
        Console.WriteLine("rig:" + (PoseMath.Problem(rig) ?? "ok"));
        rig.parent = new[] { -1, 1 };
        Console.WriteLine("rigparent:" + (PoseMath.Problem(rig) ?? "ok"));
        rig.parent = new[] { -1 };
        Console.WriteLine("riglength:" + (PoseMath.Problem(rig) ?? "ok"));
        rig.parent = new[] { -1, 0 };
        rig.mesh = null;
        Console.WriteLine("rigmesh:" + (PoseMath.Problem(rig) ?? "ok"));
        int[] map = PoseMath.MapBones(new[] { "tip", "base", "ghost" }, new[] { "base", "bellow_1", "tip" });
        Console.WriteLine("map:" + string.Join(",", map));
    }
}
"""


def _glb_nodes(glb: bytes) -> list[dict]:
    (json_len,) = struct.unpack_from("<I", glb, 12)
    return json.loads(glb[20:20 + json_len])["nodes"]


def test_engine_free_csharp_compiles_and_converts_like_gltfast(tmp_path, finger, assets):
    """Mcs compiles the message classes and PoseMath; mono runs them: a wire pose lands on the local
    pose glTFast gives the same bone when it imports the .glb (glTF (x, y, z) -> (-x, y, z),
    quaternion (x, -y, -z, w)), likewise for a Z-flipping importer; bad messages are named."""
    mcs, mono = shutil.which("mcs"), shutil.which("mono")
    if not (mcs and mono):
        pytest.skip("mcs/mono not installed (apt-get install mono-mcs): the C# is checked by name only")
    (tmp_path / "Harness.cs").write_text(_HARNESS)
    exe = tmp_path / "harness.exe"
    build = subprocess.run([mcs, "-nologo", "-warnaserror+", f"-out:{exe}", str(tmp_path / "Harness.cs"),
                            *(str(SCRIPTS / f) for f in ENGINE_FREE)], capture_output=True, text=True, timeout=120)
    assert build.returncode == 0, build.stdout + build.stderr

    rig = json.loads(assets.rig_payload("f1"))
    arm = json.loads(finger.armature_payload(0.8, 3))
    # and arbitrary 3-D local poses (the finger only bends in a plane), through the gateway's conversion
    rng = np.random.default_rng(7)
    p3_mm = rng.uniform(-50, 50, (6, 3))
    q3 = rng.normal(size=(6, 4))
    q3 /= np.linalg.norm(q3, axis=1, keepdims=True)
    u3_p, u3_q = unity_local_poses(p3_mm, q3, [-1] * 6, relative_to_parent=True)
    free = json.loads(armature_json(4, 0, "f1/base", [f"b{i}" for i in range(6)], u3_p, u3_q))["poses"]
    wire = [*rig["rest"], *arm["poses"], *free]
    lines = "\n".join(" ".join(repr(float(v)) for v in (*p["position"].values(), *p["orientation"].values()))
                      for p in wire)
    run = subprocess.run([mono, str(exe)], input=lines + "\n", capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    out = run.stdout.strip().splitlines()
    rows = np.array([[float(x) for x in line.split()] for line in out[:len(wire)]])

    # expected: glTF-frame local poses (the glb's own nodes for the rest pose; the shape core's
    # curl for the armature), put through each importer's map
    nodes = {n["name"]: n for n in _glb_nodes(assets.glb) if "translation" in n}
    curl = finger.gltf_local(0.8)
    gltf = [(np.array(nodes[name]["translation"]), np.array(nodes[name]["rotation"])) for name in rig["name"]]
    gltf += [curl[name] for name in arm["name"]]
    gltf += [(MM_TO_M * np.asarray(SOFTTWIN_TO_GLTF) @ p, np.concatenate((np.asarray(SOFTTWIN_TO_GLTF) @ q[:3], q[3:])))
             for p, q in zip(p3_mm, q3)]
    for row, wire_pose, (t, q) in zip(rows, wire, gltf):
        fast, flipz, protocol = row[:7], row[7:14], row[14:]
        for got, want_t, want_q in ((fast, t * [-1, 1, 1], q * [1, -1, -1, 1]),
                                    (flipz, t * [1, 1, -1], q * [-1, -1, 1, 1])):
            assert np.allclose(got[:3], want_t, atol=2e-6), (got, want_t)
            assert np.allclose(got[3:], want_q, atol=2e-6) or np.allclose(got[3:], -want_q, atol=2e-6), (got, want_q)
        sent = [*wire_pose["position"].values(), *wire_pose["orientation"].values()]
        assert np.allclose(protocol, sent, atol=1e-6)
    tail = dict(line.split(":", 1) for line in out[len(wire):])
    assert tail["good"] == "ok"
    assert "entries but poses" in tail["short"]
    assert "not finite" in tail["nan"]
    assert tail["noheader"] == "no header"
    assert tail["map"] == "2,0,-1"
    assert tail["rig"] == "ok"
    assert "bad parent index of tip" in tail["rigparent"]
    assert "differ in length" in tail["riglength"]
    assert "mesh reference" in tail["rigmesh"]
